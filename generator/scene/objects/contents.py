"""Solid contents of transparent vessels (recipe `contents`): pills, beans, pebbles or a spoon,
dropped into a settled vessel with physics (PyBullet, the vessel a static triangle mesh: its inside
is concave) and freed from any interpenetration on the real meshes, as clutter does on the table.

The pieces start inside the vessel's cavity, clear of the glass and of each other (a bottle's neck
would not let them in from above); a spoon starts standing on the floor, leaning, and comes to rest
against the rim. What the liquid then fills is the cavity minus the pieces (liquids.fill_cavity).
"""

from __future__ import annotations

import colorsys
from collections import Counter
from dataclasses import dataclass

import numpy as np
import trimesh

from generator.recipe import ContentKind, Contents
from generator.rng import pick_weighted, uniform
from generator.scene.description import Material
from generator.scene.layout import clutter, physics
from generator.scene.objects.packing import Packing

SPAWN_GAP = 1e-3  # metres a starting piece keeps from the cavity's wall and from the other pieces
SPAWN_CANDIDATES = 600  # points drawn in the cavity's bounding box for the starting spots
ROUNDS = 3  # drops: pieces with no starting room start again above the settled ones (a narrow vessel)
SEPARATE_PASSES = 8  # a heap: freeing one pair pushes on the next
SEPARATE_CLEARANCE = 2e-5  # metres a separating move goes beyond touching (see clutter.separate)
RESETTLES = 2  # settles after taking out pieces the separation could not free
OUT_TOLERANCE = 1e-3  # a piece whose lowest point is farther outside the cavity fell out of the vessel


@dataclass
class Piece:
    """One settled content piece: its mesh (own frame), world pose and material."""

    kind: str
    mesh: trimesh.Trimesh
    object_to_world: np.ndarray
    material: Material
    size: float
    reaches_out: bool  # part of it is above the vessel's rim (a spoon): its own id in mask_obj


def make_piece(kind: str, size: float, rng: np.random.Generator) -> tuple[trimesh.Trimesh, Material]:
    """A piece's closed mesh about its centroid (a spoon: along +z, bowl at z = 0) and material."""
    if kind == "pill":
        mesh = _pill(size, rng)
    elif kind == "bean":
        mesh = _bean(size, rng)
    elif kind == "pebble":
        mesh = _pebble(size, rng)
    else:
        return _spoon(size, rng), _metal(rng)
    mesh.apply_translation(-mesh.center_mass)
    return mesh, _material(kind, rng)


def _pill(size: float, rng) -> trimesh.Trimesh:
    """A capsule, or a flat round tablet (a third of the draws)."""
    if rng.uniform() < 1 / 3:
        return trimesh.creation.cylinder(radius=size / 2, height=size * rng.uniform(0.3, 0.45), sections=32)
    radius = size * rng.uniform(0.18, 0.3)
    return trimesh.creation.capsule(height=size - 2 * radius, radius=radius, count=[16, 16])


def _bean(size: float, rng) -> trimesh.Trimesh:
    """A kidney: a flattened ellipsoid bent about its short axis (its hull collides)."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    v = mesh.vertices * [size / 2, size * rng.uniform(0.3, 0.38), size * rng.uniform(0.22, 0.3)]
    v[:, 1] += rng.uniform(0.1, 0.25) * (v[:, 0] ** 2) / (size / 2)
    return trimesh.Trimesh(v, mesh.faces, process=False)


def _pebble(size: float, rng) -> trimesh.Trimesh:
    """A smooth irregular stone: the hull of a sphere with low-frequency bumps, flattened."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    directions = rng.normal(size=(4, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    bumps = sum(rng.uniform(0.04, 0.12) * (sphere.vertices @ d) ** 2 for d in directions)
    v = sphere.vertices * (1 + bumps)[:, None]
    v = v * [size / 2, size * rng.uniform(0.3, 0.45), size * rng.uniform(0.18, 0.32)] / np.abs(v).max(0)
    return trimesh.convex.convex_hull(v)


def _spoon(length: float, rng) -> trimesh.Trimesh:
    """A teaspoon along +z: an elliptic bowl (a dish 1.2 mm thick, open towards +y) at z = 0 and a
    flat handle widening to its end, one closed solid (manifold booleans)."""
    bowl_length = length * rng.uniform(0.28, 0.34)
    width, depth, t = bowl_length * rng.uniform(0.58, 0.68), bowl_length * 0.2, 0.0012
    outer = trimesh.creation.icosphere(subdivisions=4)
    inner = outer.copy()
    outer.apply_scale([width / 2, depth, bowl_length / 2])
    inner.apply_scale([width / 2 - t, depth - t, bowl_length / 2 - t])
    lower = trimesh.creation.box(extents=[width * 2, depth * 2, bowl_length * 2])
    lower.apply_translation([0, -depth, 0])
    dish = outer.intersection(lower, engine="manifold").difference(inner, engine="manifold")
    neck, end = width * 0.12, width * rng.uniform(0.3, 0.4)
    z0, z1 = bowl_length * 0.4, length - bowl_length / 2
    corners = [[x * w, y, z] for z, w in ((z0, neck), (z1, end)) for x in (-0.5, 0.5) for y in (-t, 0.0)]
    handle = trimesh.convex.convex_hull(np.array(corners))
    spoon = dish.union(handle, engine="manifold")
    spoon.apply_translation([0, 0, bowl_length / 2])
    return spoon


def _material(kind: str, rng) -> Material:
    if kind == "pill":  # white or a bright coating
        colour = (
            colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.5, 0.9), rng.uniform(0.6, 0.95))
            if rng.uniform() < 0.6
            else (0.9, 0.9, 0.88)
        )
        return Material(
            name="content_pill", transparent=False, material_class="plastic",
            base_color=list(colour), roughness=float(rng.uniform(0.25, 0.5)),
        )  # fmt: skip
    if kind == "bean":  # brown, red, black or white beans, waxy
        hue, sat, val = [(0.06, 0.7, 0.35), (0.0, 0.75, 0.3), (0.0, 0.1, 0.05), (0.1, 0.15, 0.85)][rng.integers(4)]
        colour = colorsys.hsv_to_rgb(hue + rng.uniform(-0.02, 0.02), sat, val * rng.uniform(0.8, 1.1))
        return Material(
            name="content_bean", transparent=False, material_class="organic",
            base_color=list(colour), roughness=float(rng.uniform(0.3, 0.5)),
        )  # fmt: skip
    colour = colorsys.hsv_to_rgb(rng.uniform(0.05, 0.12), rng.uniform(0.0, 0.3), rng.uniform(0.2, 0.6))
    return Material(
        name="content_pebble", transparent=False, material_class="stone",
        base_color=list(colour), roughness=float(rng.uniform(0.6, 0.9)),
    )  # fmt: skip


def _metal(rng) -> Material:
    grey = float(rng.uniform(0.75, 0.95))
    return Material(
        name="content_spoon", transparent=False, material_class="metal",
        base_color=[grey, grey, grey * 0.98], metallic=1.0, roughness=float(rng.uniform(0.08, 0.3)),
    )  # fmt: skip


def fill_vessel(
    vessel: trimesh.Trimesh, cavity: trimesh.Trimesh, pose: np.ndarray, settings: Contents, rng: np.random.Generator
) -> tuple[list[Piece], list[str]]:
    """Drop one drawn kind of pieces into the vessel (object frame meshes, at object-to-world `pose`):
    (the settled pieces, why pieces are missing: "3 pills: no room to start inside the vessel")."""
    kind_name = pick_weighted(rng, settings.kinds)
    kind: ContentKind = settings.kinds[kind_name]
    count = int(rng.integers(kind.count[0], kind.count[1] + 1))
    made = [make_piece(kind_name, uniform(rng, kind.size), rng) for _ in range(count)]
    glass, inside = vessel.copy().apply_transform(pose), cavity.copy().apply_transform(pose)
    drop = _Drop(kind_name, made, glass, inside, settings.max_seconds)
    drop.fill(lambda mesh: _spoon_start(mesh, cavity, glass, pose, rng), rng)
    drop.separate()
    rim, pieces = float(cavity.bounds[1, 2]), []
    for i in drop.live():
        (mesh, material), p = made[i], drop.poses[i]
        world = trimesh.transform_points(mesh.vertices, p)
        if trimesh.proximity.signed_distance(inside, world[[np.argmin(world[:, 2])]])[0] < -OUT_TOLERANCE:
            drop.reasons[i] = "fell out of the vessel"
            continue
        local_z = trimesh.transform_points(mesh.vertices, np.linalg.inv(pose) @ p)[:, 2]  # the vessel's frame
        pieces.append(Piece(kind_name, mesh, p, material, float(np.max(mesh.extents)), bool(local_z.max() > rim)))
    tally = Counter(drop.reasons.values())
    return pieces, [f"{n} {kind_name}{'s' if n > 1 else ''}: {why}" for why, n in sorted(tally.items())]


class _Drop:
    """The pieces of one vessel on their way down: a pose per piece (None: not in the vessel) and why
    each missing piece is missing."""

    def __init__(self, kind: str, made, glass: trimesh.Trimesh, inside: trimesh.Trimesh, max_seconds: float):
        self.kind, self.made, self.glass, self.inside, self.max_seconds = kind, made, glass, inside, max_seconds
        self.bodies = [physics.convex_pieces(m, slabs=10) if kind == "spoon" else [_collision_hull(m)] for m, _ in made]
        self.poses: list[np.ndarray | None] = [None] * len(made)
        self.reasons: dict[int, str] = {}

    def live(self) -> list[int]:
        return [i for i, p in enumerate(self.poses) if p is not None and i not in self.reasons]

    def fill(self, spoon_start, rng) -> None:
        """Start and settle the pieces, in up to ROUNDS drops: the pieces that found no starting room
        start again above the settled ones."""
        waiting = list(range(len(self.made)))
        for _ in range(1 if self.kind == "spoon" else ROUNDS):
            if self.kind == "spoon":
                starts = [spoon_start(self.made[i][0]) for i in waiting]
            else:
                taken = [(self.poses[i][:3, 3], _radius(self.made[i][0])) for i in self.live()]
                starts = _spots(self.inside, [self.made[i][0] for i in waiting], rng, taken)
            for i, start in zip(waiting, starts, strict=True):
                self.poses[i] = start
            if all(start is None for start in starts):
                break
            waiting = [i for i in waiting if self.poses[i] is None]
            self._settle()
            if not waiting:
                break
        self.reasons.update({i: "no room to start inside the vessel" for i in waiting})

    def separate(self) -> None:
        """Free interpenetrations on the real meshes (clutter.separate); pieces left stuck are taken
        out and the rest settle again (what lay on them), up to RESETTLES times."""
        for attempt in range(RESETTLES + 1):
            live = self.live()
            poses = [self.poses[i] for i in live]
            contacts = clutter.Contacts([self.made[i][0] for i in live], [self.glass], [])
            stuck = clutter.separate(contacts, poses, SEPARATE_PASSES, clearance=SEPARATE_CLEARANCE)
            for i, p in zip(live, poses, strict=True):
                self.poses[i] = p
            for k in stuck:
                self.reasons[live[k]] = "stuck in the glass or another piece after the settle"
            if not stuck or attempt == RESETTLES:
                return
            self._settle()

    def _settle(self) -> None:
        live = self.live()
        settled = physics.settle_from(
            [self.bodies[i] for i in live], [self.poses[i] for i in live], [self.glass],
            floor_z=float(self.inside.bounds[0, 2]), max_seconds=self.max_seconds,
        )  # fmt: skip
        for i, p in zip(live, settled.poses, strict=True):
            self.poses[i] = p
            if p is None:
                self.reasons[i] = "fell out of the vessel"


def _radius(mesh: trimesh.Trimesh) -> float:
    return float(np.linalg.norm(mesh.vertices, axis=1).max())


def _collision_hull(mesh: trimesh.Trimesh) -> physics.Piece:
    """The hull of the mesh's vertices farthest out in 162 even directions: a convex-vs-triangle-mesh
    step costs per hull vertex. It lies within ~1 % of the radius of the full hull; what that lets a
    piece sink into the glass, the separation pass on the real meshes undoes."""
    directions = trimesh.creation.icosphere(subdivisions=2).vertices
    return physics.hull(mesh.vertices[np.unique(np.argmax(mesh.vertices @ directions.T, axis=0))])


def _spots(inside: trimesh.Trimesh, meshes: list[trimesh.Trimesh], rng, taken) -> list[np.ndarray | None]:
    """Starting poses (random rotations) whose bounding spheres lie inside the world-frame cavity,
    SPAWN_GAP clear of its wall, of each other and of the `taken` spheres (centre, radius); lowest
    spots first (the pieces fall less). None where no spot is left."""
    packing = Packing(inside, rng, SPAWN_CANDIDATES).sorted_by_height()
    for centre, radius in taken:
        packing.place(centre, radius)
    out = []
    for mesh in meshes:
        radius = _radius(mesh)
        fits = packing.fits(radius + SPAWN_GAP)
        if not len(fits):
            out.append(None)
            continue
        centre = packing.points[fits[0]]
        packing.place(centre, radius)
        pose = np.eye(4)
        pose[:3, :3] = physics.uniform_rotation(rng)
        pose[:3, 3] = centre
        out.append(pose)
    return out


def _spoon_start(
    spoon: trimesh.Trimesh, cavity: trimesh.Trimesh, glass: trimesh.Trimesh, pose: np.ndarray, rng
) -> np.ndarray | None:
    """A spoon standing on the cavity's floor on the vessel's axis, leaning a little: the first lean
    (drawn, then upright) that clears the glass, or None (a narrow neck or a cap keeps it out)."""
    yaw = rng.uniform(0, 2 * np.pi)
    contacts = clutter.Contacts([spoon], [glass], [])
    for lean in (rng.uniform(0.1, 0.3), 0.0):
        local = (
            trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
            @ trimesh.transformations.translation_matrix([0, 0, cavity.bounds[0, 2] + SPAWN_GAP])
            @ trimesh.transformations.rotation_matrix(lean, [1, 0, 0])
        )
        local[:3, 3] += [0, 0, -trimesh.transform_points(spoon.vertices, local)[:, 2].min() + local[2, 3]]
        start = pose @ local
        if not contacts.collides(0, start, [start], ("surface", 0)):
            return start
    return None
