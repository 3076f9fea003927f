"""Physics placement: objects dropped from seeded poses onto the table (or into a container) and
settled with PyBullet (Bullet, as in Kubric), before any view is rendered.

Why PyBullet and not Blender's rigid-body world (also Bullet): the scene layer stays free of bpy, so
settling runs, and is tested, without a renderer; the settled poses are plain matrices in the scene
description that every renderer adapter consumes unchanged. One DIRECT (headless) client per scene,
fixed step and solver settings, bodies added in a fixed order: the same inputs give bit-identical poses.

Collision shapes: each object's convex hull (a glass cannot hold another object; its outside is
exact, which is what contacts touch), static supports as boxes (table top, marker plate, container
floor and walls). The table is a thick box so that nothing tunnels through it.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

GRAVITY = 9.81  # m/s^2
STEP_HZ = 480  # 2 mm vessel walls: at 240 Hz a falling object sinks 1.5 mm into one (tests/test_physics.py)
SOLVER_ITERATIONS = 50
CHECK_EVERY = 24  # steps between settle checks (20 per simulated second)
STILL_CHECKS = 4  # consecutive still checks that make a body settled
STILL_SPEED = 0.005  # m/s of the centre of mass
STILL_SPIN = 0.05  # rad/s
FELL_BELOW = 0.05  # a centre of mass this far under its support top left the support
SLABS = 8  # slices per object (convex_pieces)
SECTORS = 12  # wedges per slice of a vessel or ring (convex_pieces)
MAX_HULL_POINTS = 20000  # points a hull is computed from (thinned evenly beyond)
TABLE_DEPTH = 0.5  # collision thickness under the table top (anti-tunnelling)
# Bullet pads every shape by its margin (1 mm by default: resting objects float 1 mm, twice that
# between two objects); 0.1 mm keeps contacts within the 0.1 mm the contact checks resolve
MARGIN = 1e-4


@dataclass(frozen=True)
class Box:
    """A static support box: half extents and its world pose (4x4)."""

    half: tuple[float, float, float]
    pose: np.ndarray


@dataclass(frozen=True)
class Material:
    """Contact properties (Bullet's combined friction is the product of both bodies')."""

    friction: float = 0.6
    restitution: float = 0.05
    rolling_friction: float = 0.002  # stops a sphere or a lying cylinder from rolling for ever
    spinning_friction: float = 0.002
    linear_damping: float = 0.04  # Blender's rigid-body defaults
    angular_damping: float = 0.1
    density: float = 1000.0  # kg/m^3 of the convex hull (masses only set ratios here)


@dataclass
class Settled:
    """The result of one settle: a pose per body (None: dropped) and, for dropped ones, why."""

    poses: list[np.ndarray | None]
    problems: list[str | None]
    sim_seconds: float
    settled: bool  # every kept body came to rest before the cap
    moving: list[int] = field(default_factory=list)  # bodies still moving at the cap (kept)


@dataclass(frozen=True)
class Piece:
    """A convex collision piece: its hull's vertices and triangles, volume and centroid."""

    vertices: np.ndarray
    faces: np.ndarray
    volume: float
    centroid: np.ndarray


def hull(points: np.ndarray) -> Piece:
    """The convex hull of points (qhull with joggle: many co-circular points otherwise stall it)."""
    points = np.asarray(points, np.float64)
    points = points[:: max(1, len(points) // MAX_HULL_POINTS)]
    qh = ConvexHull(points, qhull_options="QJ")
    used, faces = np.unique(qh.simplices, return_inverse=True)
    vertices, faces = points[used], faces.reshape(-1, 3)
    # volume and centroid of the tetrahedra from an inner point to each face (any face winding)
    inner = vertices.mean(0)
    tri = vertices[faces] - inner
    volumes = np.abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6
    volume = float(volumes.sum())
    centroid = inner + (volumes[:, None] * tri.sum(1) / 4).sum(0) / volume if volume > 0 else inner
    return Piece(vertices, faces, volume, centroid)


def convex_pieces(mesh: trimesh.Trimesh, slabs: int = SLABS, sectors: int = 1) -> list[Piece]:
    """Convex pieces of an object: the hulls of `slabs` slices across its object-frame z axis (a
    vessel's axis), each cut into `sectors` wedges about that axis. Slices follow a neck, a stem or
    a waist, where one hull would hold a leaning neighbour in the air; wedges (sectors > 1, for
    vessels and rings) leave an opening open, where a hull would be an invisible lid. A piece
    includes the outline where the mesh crosses its cut planes, so the pieces close up."""
    v = np.asarray(mesh.vertices, np.float64)
    a, b = v[mesh.edges_unique[:, 0]], v[mesh.edges_unique[:, 1]]
    cuts = np.linspace(v[:, 2].min(), v[:, 2].max(), slabs + 1)
    outline = []  # where the mesh's edges cross each cut plane
    for z in cuts:
        crossing = (a[:, 2] - z) * (b[:, 2] - z) < 0
        t = (z - a[crossing, 2]) / (b[crossing, 2] - a[crossing, 2])
        outline.append(a[crossing] + t[:, None] * (b[crossing] - a[crossing]))
    pieces = []
    for k in range(slabs):
        slab = v[(v[:, 2] >= cuts[k]) & (v[:, 2] <= cuts[k + 1])]
        points = np.concatenate([slab, outline[k], outline[k + 1]])
        for wedge in _wedges(points, sectors):
            if len(wedge) >= 4 and np.ptp(wedge, axis=0).min() > 1e-6:
                pieces.append(hull(wedge))
    return pieces or [hull(v)]


def _wedges(points: np.ndarray, sectors: int) -> list[np.ndarray]:
    """The points of each of `sectors` equal wedges about the z axis; points on a wedge's bounding
    half-planes (within 1e-6 rad) and on the axis belong to both neighbours / every wedge."""
    if sectors == 1:
        return [points]
    width = 2 * np.pi / sectors
    angle = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    on_axis = np.hypot(points[:, 0], points[:, 1]) < 1e-9
    out = []
    for j in range(sectors):
        offset = np.mod(angle - j * width + 1e-6, 2 * np.pi)  # 0 at the wedge's first edge
        out.append(points[on_axis | (offset <= width + 2e-6)])
    return out


def uniform_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3) (a normalised 4-D Gaussian quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return trimesh.transformations.quaternion_matrix(q)[:3, :3]


def _footprint(vertices: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """(xy centre, radius, bottom z, top z) of world-frame vertices: the column they occupy."""
    lo, hi = vertices.min(0), vertices.max(0)
    centre = (lo[:2] + hi[:2]) / 2
    return centre, float(np.linalg.norm(vertices[:, :2] - centre, axis=1).max()), float(lo[2]), float(hi[2])


def drop_pose(
    vertices: np.ndarray, rotation: np.ndarray, xy: np.ndarray, floor_z: float, below: list[np.ndarray], gap: float
) -> np.ndarray:
    """The pose that holds the rotated hull above `xy`, `gap` over the floor and over the top of
    every vertex set in `below` whose column it overlaps: a drop that starts clear of everything."""
    v = vertices @ rotation.T
    centre, radius, bottom, _ = _footprint(v)
    z = floor_z + gap
    for other in below:
        c, r, _, top = _footprint(other)
        if np.linalg.norm(xy - c) < radius + r + gap:
            z = max(z, top + gap)
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = [xy[0] - centre[0], xy[1] - centre[1], z - bottom]
    return pose


def settle(
    bodies: list[list[Piece]],
    rotations: list[np.ndarray],
    spots: list[np.ndarray],
    supports: list[Box],
    material: Material = Material(),
    *,
    floor_z: float = 0.0,
    sequential: bool = False,
    max_seconds: float = 4.0,
    max_speed: float = 5.0,
    gap: float = 0.005,
) -> Settled:
    """Drop the bodies (convex pieces in the object frame, e.g. convex_pieces; rotated by `rotations`,
    above `spots`) onto the static `supports` and step until every body is still or the cap is reached. `sequential`
    drops one body at a time onto the ones before it, each after the previous came to rest (a pile);
    otherwise all fall at once, stacked where their columns overlap. The cap is `max_seconds` of
    simulated time per drop. A body is dropped with a reason when it falls below `floor_z` (off the
    table, or through it) or ever moves faster than `max_speed` (an exploding contact)."""
    with _World(supports, material) as world:
        placed: list[np.ndarray] = []
        for pieces, rot, xy in zip(bodies, rotations, spots, strict=True):
            v = np.concatenate([p.vertices for p in pieces])
            pose = drop_pose(v, rot, xy, floor_z, world.vertices() if sequential else placed, gap)
            placed.append(trimesh.transform_points(v, pose))
            world.add(pieces, pose)
            if sequential:
                world.run(max_seconds, floor_z, max_speed)
        if not sequential:
            world.run(max_seconds, floor_z, max_speed)
        return world.result()


def settle_from(
    bodies: list[list[Piece]],
    poses: list[np.ndarray],
    statics: list[trimesh.Trimesh],
    material: Material = Material(),
    *,
    floor_z: float,
    max_seconds: float,
    max_speed: float = 5.0,
) -> Settled:
    """Let the bodies (convex pieces, object frame) fall from object-to-world `poses` that are clear of
    everything, inside the static world-frame triangle meshes `statics` (concave: a vessel's inside),
    all at once, until still or `max_seconds`; a body under `floor_z` left them (see settle)."""
    with _World([], material, statics) as world:
        for pieces, pose in zip(bodies, poses, strict=True):
            world.add(pieces, pose)
        world.run(max_seconds, floor_z, max_speed)
        return world.result()


class _World:
    """One headless Bullet world: static support boxes and triangle meshes, dynamic convex hulls, their fate."""

    def __init__(self, supports: list[Box], material: Material, statics: list[trimesh.Trimesh] = ()):
        self.supports, self.material, self.statics = supports, material, list(statics)
        self.ids: list[int] = []
        self.hulls: list[np.ndarray] = []  # every piece's vertices, object frame
        self.coms: list[np.ndarray] = []
        self.problems: list[str | None] = []
        self.still: list[int] = []
        self.seconds = 0.0

    def __enter__(self) -> _World:
        with _quiet_stdout():
            import pybullet  # noqa: PLC0415 - pybullet prints its build time on import: inside _quiet_stdout

            self.pb = pybullet
            self.client = pybullet.connect(pybullet.DIRECT)
        self.folder = tempfile.TemporaryDirectory(prefix="opacify-physics-")
        self._call("setGravity", 0, 0, -GRAVITY)
        self._call(
            "setPhysicsEngineParameter",
            fixedTimeStep=1.0 / STEP_HZ,
            numSolverIterations=SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
        )
        for box in self.supports:
            shape = self._call("createCollisionShape", self.pb.GEOM_BOX, halfExtents=box.half)
            self._contact(self._call("createMultiBody", 0, shape, -1, *_position_quaternion(box.pose)))
        for mesh in self.statics:  # a BVH triangle mesh: Bullet collides it on both sides, no hull
            piece = Piece(np.asarray(mesh.vertices), np.asarray(mesh.faces), 0.0, np.zeros(3))
            shape = self._call(
                "createCollisionShape",
                self.pb.GEOM_MESH,
                fileName=self._obj([piece], np.zeros(3)),
                flags=self.pb.GEOM_FORCE_CONCAVE_TRIMESH,
            )
            self._contact(self._call("createMultiBody", 0, shape, -1, [0, 0, 0], [0, 0, 0, 1]))
        return self

    def __exit__(self, *exc) -> None:
        self.pb.disconnect(physicsClientId=self.client)
        self.folder.cleanup()

    def _obj(self, pieces: list[Piece], origin: np.ndarray) -> str:
        """An OBJ of the pieces, one `o` group each: Bullet makes a compound of one convex hull per
        group (its API takes a compound's vertices only from a file). Named by content: Bullet
        caches meshes by file name."""
        lines, first = [], 1
        for k, piece in enumerate(pieces):
            lines.append(f"o piece{k}")
            lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in (piece.vertices - origin).tolist()]
            lines += [f"f {a} {b} {c}" for a, b, c in (piece.faces + first).tolist()]
            first += len(piece.vertices)
        text = "\n".join(lines) + "\n"
        path = Path(self.folder.name) / f"{hashlib.sha1(text.encode()).hexdigest()}.obj"
        path.write_text(text)
        return str(path)

    def _call(self, name: str, *args, **kwargs):
        return getattr(self.pb, name)(*args, **kwargs, physicsClientId=self.client)

    def _contact(self, body: int) -> None:
        m = self.material
        self._call(
            "changeDynamics",
            body,
            -1,
            lateralFriction=m.friction,
            restitution=m.restitution,
            rollingFriction=m.rolling_friction,
            spinningFriction=m.spinning_friction,
            linearDamping=m.linear_damping,
            angularDamping=m.angular_damping,
            collisionMargin=MARGIN,
        )

    def add(self, pieces: list[Piece], pose: np.ndarray) -> None:
        """A dynamic body of convex pieces (object frame), about its centre of mass, at object-to-world `pose`."""
        volumes = np.array([max(p.volume, 1e-12) for p in pieces])
        com = np.average([p.centroid for p in pieces], axis=0, weights=volumes)
        shape = self._call("createCollisionShape", self.pb.GEOM_MESH, fileName=self._obj(pieces, com))
        mass = float(volumes.sum()) * self.material.density
        com_pose = pose @ trimesh.transformations.translation_matrix(com)
        body = self._call("createMultiBody", mass, shape, -1, *_position_quaternion(com_pose))
        self._contact(body)
        self.ids.append(body)
        self.hulls.append(np.concatenate([p.vertices for p in pieces]))
        self.coms.append(com)
        self.problems.append(None)
        self.still.append(0)

    def pose(self, i: int) -> np.ndarray:
        position, quaternion = self._call("getBasePositionAndOrientation", self.ids[i])
        com_pose = trimesh.transformations.quaternion_matrix(np.roll(quaternion, 1))
        com_pose[:3, 3] = position
        return com_pose @ trimesh.transformations.translation_matrix(-self.coms[i])

    def kept(self) -> list[int]:
        return [i for i, problem in enumerate(self.problems) if problem is None]

    def vertices(self) -> list[np.ndarray]:
        """World hull vertices of the bodies still in the world."""
        return [trimesh.transform_points(self.hulls[i], self.pose(i)) for i in self.kept()]

    def run(self, max_seconds: float, floor_z: float, max_speed: float) -> None:
        """Step until every kept body has been still for STILL_CHECKS checks, or for max_seconds."""
        for i in self.kept():
            self.still[i] = 0
        for _ in range(max(1, int(round(max_seconds * STEP_HZ / CHECK_EVERY)))):
            for _ in range(CHECK_EVERY):
                self._call("stepSimulation")
            self.seconds += CHECK_EVERY / STEP_HZ
            for i in self.kept():
                self._check(i, floor_z, max_speed)
            if all(self.still[i] >= STILL_CHECKS for i in self.kept()):
                return

    def _check(self, i: int, floor_z: float, max_speed: float) -> None:
        (x, y, z), _ = self._call("getBasePositionAndOrientation", self.ids[i])
        v, w = (float(np.linalg.norm(a)) for a in self._call("getBaseVelocity", self.ids[i]))
        if v > max_speed:
            self.problems[i] = f"exploded (moved at {v:.1f} m/s, more than {max_speed:g} m/s)"
        elif z < floor_z - FELL_BELOW:
            self.problems[i] = "fell off the table" if _outside(x, y, self.supports) else "went through the table"
        if self.problems[i] is not None:
            self._call("removeBody", self.ids[i])
        else:
            self.still[i] = self.still[i] + 1 if v < STILL_SPEED and w < STILL_SPIN else 0

    def result(self) -> Settled:
        poses = [self.pose(i) if p is None else None for i, p in enumerate(self.problems)]
        moving = [i for i in self.kept() if self.still[i] < STILL_CHECKS]
        return Settled(poses, list(self.problems), self.seconds, not moving, moving)


@contextmanager
def _quiet_stdout():
    """Process-level stdout closed: pybullet's C code prints its build time there on the first
    connect, which would corrupt `--progress jsonl` and other machine-read output."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
            libc.fflush(None)  # what C buffered goes to /dev/null, not to the restored stdout
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _position_quaternion(pose: np.ndarray):
    q = trimesh.transformations.quaternion_from_matrix(pose)  # w, x, y, z
    return pose[:3, 3].tolist(), [q[1], q[2], q[3], q[0]]


def _outside(x: float, y: float, supports: list[Box]) -> bool:
    """Whether (x, y) lies outside every support's footprint (it fell past an edge)."""
    for box in supports:
        local = np.linalg.inv(box.pose) @ np.array([x, y, 0.0, 1.0])
        if abs(local[0]) <= box.half[0] and abs(local[1]) <= box.half[1]:
            return False
    return True
