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

import numpy as np
import trimesh

from generator.recipe import Placement
from generator.scene import physics
from generator.scene.description import Material

CONTACT_TOL = 1e-3  # metres: an object farther than this from every surface floats
SNAP_MAX = 0.008  # a float this small is a chord of the collision pieces, not a missing support
SNAP_GAP = 2e-4  # what a snapped object keeps from the surface it is moved onto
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
    material = physics.Material(friction=_u(rng, settings.friction), restitution=_u(rng, settings.restitution))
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
        gaps = snap(_Contacts([bodies[i].mesh for i in kept], surfaces, boxes), snapped)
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


def snap(contacts: _Contacts, poses: list[np.ndarray]) -> list[float]:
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


class _Contacts:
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
        import fcl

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
        import fcl

        if key not in self._bvh:
            self._bvh[key] = trimesh.collision.mesh_to_BVH(mesh)
        return fcl.CollisionObject(self._bvh[key], fcl.Transform(pose[:3, :3], pose[:3, 3]))


def radius(b: Body) -> float:
    v = np.concatenate([p.vertices for p in b.pieces])
    return float(np.linalg.norm(v - (v.max(0) + v.min(0)) / 2, axis=1).max())


def _u(rng, r) -> float:
    return float(rng.uniform(r[0], r[1])) if r[0] < r[1] else float(r[0])
