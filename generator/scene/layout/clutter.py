"""Physics placement of a scene (recipe `placement.mode` drop / pile): containers, drop spots, the
settle, and a contact check of the settled poses on the real meshes.

Objects may rest on collision geometry their mesh lacks: a vessel's convex pieces close its
opening (nothing falls into a glass here; contents are their own feature) and bridge a concavity
within one slice. The meshes are what is rendered and labelled, so after each settle every object's
clearance to everything else is measured on the meshes (FCL); an object more than CONTACT_TOL above
any surface is dropped with the reason, and the rest settle again without it.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import fcl
import numpy as np
import trimesh

from generator.recipe import Placement
from generator.rng import uniform
from generator.scene.description import Material
from generator.scene.layout import physics

CONTACT_TOL = 1e-3  # metres: an object farther than this from every surface floats
SNAP_MAX = 0.008  # a float this small is a chord of the collision pieces, not a missing support
SNAP_GAP = 2e-4  # what a snapped object keeps from the surface it is moved onto
SHIFT_MAX = 0.006  # separate: an object this deep in what is under it is stuck (dropped with the reason)
SHIFT_STEPS = 12  # bisection steps of a separating shift (SHIFT_MAX / 2**12 = 1.5 um)
SHIFTS = np.array([[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)  # never down: the support
SEPARATE_PASSES = 4
PILE_SPREAD = 0.25  # pile: the drop area's radius relative to drop's
# tray, bin, box: wall height range (m), wall thickness (m), floor thickness (m)
CONTAINERS = {
    "tray": ((0.02, 0.04), 0.006, 0.006),
    "bin": ((0.10, 0.18), 0.004, 0.005),
    "box": ((0.12, 0.25), 0.004, 0.004),
}


@dataclass
class Body:
    """One object to drop: its mesh (object frame) and convex collision pieces."""

    mesh: trimesh.Trimesh
    pieces: list[physics.Piece]


@dataclass
class Container:
    kind: str
    boxes: list[physics.Box]  # floor and four walls, world frame
    inner_half: tuple[float, float]
    floor_z: float  # world height of the inside floor
    material: Material

    def mesh(self) -> trimesh.Trimesh:
        parts = []
        for box in self.boxes:
            part = trimesh.creation.box(extents=2 * np.asarray(box.half))
            parts.append(part.apply_transform(box.pose))
        return trimesh.util.concatenate(parts)


@dataclass
class Outcome:
    poses: list[np.ndarray | None]  # object-to-world per body (None: dropped)
    reasons: list[str | None]  # why a body was dropped
    record: dict  # meta.json "placement"


def body(mesh: trimesh.Trimesh, category: str) -> Body:
    """Collision pieces by shape: convex primitives are their own hull; vessels and rings are cut into
    slices and wedges about their axis (an opening stays open); user meshes into slices."""
    if category in ("box", "sphere", "cylinder", "cone"):
        return Body(mesh, [physics.hull(mesh.vertices)])
    sectors = 1 if category == "user" else physics.SECTORS  # a user mesh's axis is unknown
    return Body(mesh, physics.convex_pieces(mesh, sectors=sectors))


def sample_container(kind: str, rng: np.random.Generator, radii: list[float]) -> Container:
    """A container sized to hold the objects: inside half-sides from their footprints, a wall height
    and a plastic (tray, bin) or cardboard (box) material."""
    (h_lo, h_hi), wall, floor = CONTAINERS[kind]
    half = max(1.15 * max(radii), 0.9 * float(np.sqrt(np.sum(np.square(radii))))) * rng.uniform(1.0, 1.4)
    hx, hy = half, half * rng.uniform(0.7, 1.0)
    height = float(rng.uniform(h_lo, h_hi))
    t = wall / 2
    boxes = [physics.Box((hx + wall, hy + wall, floor / 2), translation(0, 0, floor / 2))]
    for sign in (-1, 1):
        boxes.append(physics.Box((t, hy + wall, height / 2), translation(sign * (hx + t), 0, height / 2)))
        boxes.append(physics.Box((hx, t, height / 2), translation(0, sign * (hy + t), height / 2)))
    if kind == "box":  # cardboard: brown, matte
        colour = colorsys.hsv_to_rgb(rng.uniform(0.07, 0.11), rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.7))
        material = Material(
            name="container_box",
            transparent=False,
            material_class="cardboard",
            base_color=list(colour),
            roughness=float(rng.uniform(0.8, 0.95)),
        )
    else:
        colour = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.1, 0.8), rng.uniform(0.2, 0.9))
        material = Material(
            name=f"container_{kind}",
            transparent=False,
            material_class="plastic",
            base_color=list(colour),
            roughness=float(rng.uniform(0.25, 0.6)),
        )
    return Container(kind, boxes, (hx, hy), floor, material)


def translation(x: float, y: float, z: float) -> np.ndarray:
    return trimesh.transformations.translation_matrix([x, y, z])


def drop(
    bodies: list[Body],
    settings: Placement,
    rng: np.random.Generator,
    supports: list[tuple[physics.Box, trimesh.Trimesh]],
    floor_z: float,
    free_half: tuple[float, float],
    origin: np.ndarray,
    container: Container | None,
) -> Outcome:
    """Drop the bodies from seeded orientations over seeded spots inside `free_half` about `origin`
    (the table, the plate's free square or the container's inside) and settle them; supports are
    (collision box, mesh) pairs. Floating objects are dropped and the others settled again."""
    material = physics.Material(
        friction=uniform(rng, settings.friction), restitution=uniform(rng, settings.restitution)
    )
    rotations = [physics.uniform_rotation(rng) for _ in bodies]
    radii = [radius(b) for b in bodies]
    pile = settings.mode == "pile"
    reach = settings.spread * 1.6 * float(np.sqrt(np.sum(np.square(radii)))) * (PILE_SPREAD if pile else 1.0)
    spots = []
    for r in radii:
        rho, angle = np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        limit = np.maximum(np.asarray(free_half) - r, 0.0)  # the whole object over the free area
        local = np.minimum(reach * rho, limit) * np.array([np.cos(angle), np.sin(angle)])
        spots.append((origin @ [local[0], local[1], 0.0, 1.0])[:2])
    boxes = [b for b, _ in supports] + (container.boxes if container else [])
    surfaces = [m for _, m in supports] + ([container.mesh()] if container else [])
    reasons: list[str | None] = [None] * len(bodies)
    seconds, rounds = 0.0, 0
    while True:
        live = [i for i, r in enumerate(reasons) if r is None]
        settled = physics.settle(
            [bodies[i].pieces for i in live],
            [rotations[i] for i in live],
            [spots[i] for i in live],
            boxes,
            material,
            floor_z=floor_z,
            sequential=pile,
            max_seconds=settings.max_seconds,
        )
        seconds, rounds = seconds + settled.sim_seconds, rounds + 1
        for i, problem in zip(live, settled.problems, strict=True):
            reasons[i] = problem
        poses = dict(zip(live, settled.poses, strict=True))
        kept = [i for i in live if reasons[i] is None]
        snapped = [poses[i] for i in kept]
        contacts = Contacts([bodies[i].mesh for i in kept], surfaces, boxes)
        stuck = [kept[k] for k in separate(contacts, snapped)]
        for i in stuck:
            reasons[i] = (
                f"stuck inside another object after the settle (no shift up to {SHIFT_MAX * 1000:g} mm frees it)"
            )
        if stuck:
            continue  # settle again without it
        gaps = snap(contacts, snapped)
        poses.update(zip(kept, snapped, strict=True))
        floating = [(i, g) for i, g in zip(kept, gaps, strict=True) if g > CONTACT_TOL]
        for i, g in floating:
            reasons[i] = f"rested on collision geometry its mesh lacks ({g * 1000:.1f} mm above every surface)"
        if not floating:
            break
    record = {
        "mode": settings.mode,
        "container": container.kind if container else None,
        "friction": material.friction,
        "restitution": material.restitution,
        "sim_seconds": round(seconds, 4),
        "rounds": rounds,
        "settled": settled.settled,
    }
    return Outcome([poses.get(i) if reasons[i] is None else None for i in range(len(bodies))], reasons, record)


def separate(
    contacts: Contacts, poses: list[np.ndarray], passes: int = SEPARATE_PASSES, clearance: float = 0.0
) -> list[int]:
    """Free the objects whose meshes cut into each other or into a surface: for each such pair, the
    shortest move along SHIFTS (of either object; a surface stays) that frees the pair, in passes
    until nothing collides (what rests on a moved object is freed in the next pass). Bullet rests
    bodies slightly inside each other (1-4 mm on a thin rim, where a piece's contact flickers); the
    rendered meshes must not. Each move goes `clearance` beyond the touching point (in a heap, a
    move that frees a pair just so is undone by the next pair's). `poses` are updated in place;
    returns the objects still colliding after `passes` (left interlocked by the engine: no move up
    to SHIFT_MAX frees them)."""
    for _ in range(passes):
        pairs = contacts.colliding(poses)
        if not pairs:
            return []
        for i, other in pairs:
            if not contacts.collides(i, poses[i], poses, other):
                continue  # freed by an earlier move of this pass
            moves = [(i, _shift(contacts, i, poses, other))]
            if other[0] == "object":
                moves.append((other[1], _shift(contacts, other[1], poses, ("object", i))))
            moves = [(k, step) for k, step in moves if step is not None]
            if moves:
                k, step = min(moves, key=lambda move: float(np.linalg.norm(move[1])))
                step = step * (1 + clearance / float(np.linalg.norm(step)))
                poses[k] = translation(*step) @ poses[k]
    return sorted({max(i, other[1]) if other[0] == "object" else i for i, other in contacts.colliding(poses)})


def _shift(contacts: Contacts, i: int, poses: list[np.ndarray], other: tuple[str, int]) -> np.ndarray | None:
    """The shortest move along SHIFTS (each bisected) that frees object i from `other` (an object or
    a surface), None when none up to SHIFT_MAX does."""

    def clear(step: np.ndarray) -> bool:
        return not contacts.collides(i, translation(*step) @ poses[i], poses, other)

    best = None
    for direction in SHIFTS:
        if not clear(direction * SHIFT_MAX):
            continue
        low, high = 0.0, SHIFT_MAX
        for _ in range(SHIFT_STEPS):
            mid = (low + high) / 2
            low, high = (low, mid) if clear(direction * mid) else (mid, high)
        if best is None or high < np.linalg.norm(best):
            best = direction * high
    return best


def snap(contacts: Contacts, poses: list[np.ndarray]) -> list[float]:
    """Move each object that floats by at most SNAP_MAX (resting on the chord of a collision piece,
    inside a vessel or along a curved wall) straight onto the nearest mesh, SNAP_GAP short of it,
    unless that would bring it closer to anything else; repeated while it helps (what rests on a
    moved object follows). `poses` are updated in place; returns the clearances after snapping."""
    gaps = [contacts.clearance(i, poses)[0] for i in range(len(poses))]
    for _ in range(len(poses)):
        moved = False
        for i, gap in enumerate(gaps):
            if CONTACT_TOL < gap <= SNAP_MAX:
                _, step = contacts.clearance(i, poses)
                shifted = trimesh.transformations.translation_matrix(step * (1 - SNAP_GAP / gap)) @ poses[i]
                if contacts.clearance(i, [*poses[:i], shifted, *poses[i + 1 :]], shortcut=False)[0] >= SNAP_GAP / 2:
                    poses[i], moved = shifted, True
        if not moved:
            return gaps
        gaps = [contacts.clearance(i, poses)[0] for i in range(len(poses))]
    return gaps


class Contacts:
    """Clearances of posed meshes to each other and to the supports' meshes, on the triangle meshes
    (FCL; each BVH built once, when first needed), not on the collision pieces."""

    def __init__(self, meshes: list[trimesh.Trimesh], surfaces: list[trimesh.Trimesh], boxes: list[physics.Box]):
        self.meshes, self.surfaces, self.boxes = meshes, surfaces, boxes
        self._bvh: dict[tuple[str, int], object] = {}

    def clearance(self, i: int, poses: list[np.ndarray], shortcut: bool = True) -> tuple[float, np.ndarray | None]:
        """(distance from object i to the nearest other mesh or surface, the step from it to that
        mesh's nearest point). Shortcut: an object whose lowest vertex lies on a support box's top
        face (within CONTACT_TOL, inside the face) touches it; no distance query is needed."""
        world = trimesh.transform_points(self.meshes[i].vertices, poses[i])
        if shortcut and self._on_a_top(world):
            return 0.0, None
        me = self._object(("object", i), self.meshes[i], poses[i])
        others = [(("surface", k), m, np.eye(4)) for k, m in enumerate(self.surfaces)]
        others += [(("object", j), m, poses[j]) for j, m in enumerate(self.meshes) if j != i]
        best, step = np.inf, None
        lo, hi = world.min(0), world.max(0)
        for key, mesh, pose in others:
            corners = trimesh.transform_points(mesh.vertices, pose) if key[0] == "object" else mesh.bounds
            bounds = np.stack([corners.min(0), corners.max(0)])  # of the posed vertices: a turned box is no box
            apart = np.maximum(0, np.maximum(bounds.min(0) - hi, lo - bounds.max(0)))
            if np.linalg.norm(apart) >= best:  # its bounding box is farther than the best so far
                continue
            result = fcl.DistanceResult()
            d = fcl.distance(me, self._object(key, mesh, pose), fcl.DistanceRequest(True), result)
            if d < best:
                best, step = d, np.subtract(result.nearest_points[1], result.nearest_points[0])
        return max(0.0, float(best)), step

    def colliding(self, poses: list[np.ndarray]) -> list[tuple[int, tuple[str, int]]]:
        """(object, other) pairs whose meshes intersect; other is ("object", j > object) or ("surface", k)."""
        keys = [("surface", k) for k in range(len(self.surfaces))]
        pairs = []
        for i in range(len(poses)):
            candidates = keys + [("object", j) for j in range(i + 1, len(poses))]
            pairs += [(i, other) for other in candidates if self.collides(i, poses[i], poses, other)]
        return pairs

    def collides(self, i: int, pose: np.ndarray, poses: list[np.ndarray], other: tuple[str, int]) -> bool:
        """Whether object i at `pose` intersects `other`: ("surface", k), or ("object", j) at poses[j]."""
        kind, j = other
        mesh, at = (self.surfaces[j], np.eye(4)) if kind == "surface" else (self.meshes[j], poses[j])
        mine = trimesh.transform_points(self.meshes[i].vertices, pose)
        theirs = trimesh.transform_points(mesh.vertices, at) if kind == "object" else mesh.bounds
        if np.any(theirs.min(0) > mine.max(0)) or np.any(theirs.max(0) < mine.min(0)):
            return False  # bounding boxes apart
        me, them = self._object(("object", i), self.meshes[i], pose), self._object(other, mesh, at)
        return fcl.collide(me, them, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    def _on_a_top(self, world: np.ndarray) -> bool:
        low = world[world[:, 2] <= world[:, 2].min() + 1e-4]
        for box in self.boxes:
            top = box.pose[2, 3] + box.half[2]
            if abs(low[:, 2].min() - top) > CONTACT_TOL:
                continue
            local = (low - box.pose[:3, 3]) @ box.pose[:3, :3]  # boxes turn about z only
            if np.any((np.abs(local[:, 0]) <= box.half[0]) & (np.abs(local[:, 1]) <= box.half[1])):
                return True
        return False

    def _object(self, key, mesh: trimesh.Trimesh, pose: np.ndarray):
        if key not in self._bvh:
            self._bvh[key] = trimesh.collision.mesh_to_BVH(mesh)
        return fcl.CollisionObject(self._bvh[key], fcl.Transform(pose[:3, :3], pose[:3, 3]))


def radius(b: Body) -> float:
    v = np.concatenate([p.vertices for p in b.pieces])
    return float(np.linalg.norm(v - (v.max(0) + v.min(0)) / 2, axis=1).max())
