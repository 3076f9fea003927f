"""Liquid in transparent vessels (recipe `liquids`): a closed volume that follows the vessel's inner
wall (its cavity, vessels.CAVITY_GAP inside the glass) up to a flat free surface, horizontal in the
world whatever the vessel's pose, at the height that holds `fill` of the cavity's volume.

Computed after placement (the settled pose decides where "down" is), as the cavity intersected with
the half-space under the surface (manifold3d: watertight for every cavity shape, necks included).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from generator.recipe import LiquidType
from generator.rng import uniform
from generator.scene.description import Material
from generator.scene.objects.packing import Packing
from generator.scene.objects.vessels import CAVITY_GAP

LEVEL_STEPS = 30  # bisection steps of the surface height (the cavity's height / 2**30: far below 1 um)
SPILL_MARGIN = 1e-5  # the surface stays this far under the rim's lowest point (no face in the rim plane)
BUBBLE_GAP = 2e-4  # metres a bubble keeps from the liquid's surface (the glass, a piece) and other bubbles
BUBBLE_CANDIDATES = 2000  # points drawn in the liquid's bounding box for the bubbles
MIN_CAVITY = 0.1  # a user mesh's inner pocket must fill this share of its convex hull to hold liquid
CLINGING = 0.7  # share of the bubbles placed where they touch most nearly: on the glass, under the surface


@dataclass
class Fill:
    mesh: trimesh.Trimesh  # object frame of the vessel
    level_z: float  # world height of the free surface
    volume: float  # m^3
    fill: float  # share of the cavity's volume


def _below(cavity_world: trimesh.Trimesh, level: float) -> trimesh.Trimesh:
    lo, hi = cavity_world.bounds
    size = float(np.max(hi - lo)) * 2 + 1.0
    box = trimesh.creation.box(extents=[size, size, size])
    box.apply_translation([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, level - size / 2])
    return cavity_world.intersection(box, engine="manifold")


def fill_cavity(
    cavity: trimesh.Trimesh,
    pose: np.ndarray,
    fill: float,
    solids: list[trimesh.Trimesh] = (),
    spill: float | None = None,
) -> Fill | None:
    """The liquid holding `fill` (0..1) of the cavity of a vessel at object-to-world `pose`, around the
    world-frame `solids` in it (contents; the liquid keeps vessels.CAVITY_GAP from them, as from the
    glass, and rises by what they displace): the surface height is bisected until the volume under it
    matches, and capped at the lowest point of the rim (a tilted or lying vessel has spilled the
    rest; `Fill.fill` is what stayed; `spill`: that point's world height, when the cavity's top is not
    the opening's disc, as for a user mesh). None when empty."""
    if fill <= 0:
        return None
    world = cavity.copy().apply_transform(pose)
    target = fill * world.volume
    space = world
    for solid in solids:
        space = space.difference(_grown(solid, CAVITY_GAP), engine="manifold")
    if spill is None:
        rim = cavity.vertices[:, 2] >= cavity.vertices[:, 2].max() - 1e-9  # the opening's disc
        spill = float(trimesh.transform_points(cavity.vertices[rim], pose)[:, 2].min())
    spill -= SPILL_MARGIN
    low, high = float(world.bounds[0, 2]), float(world.bounds[1, 2])
    for _ in range(LEVEL_STEPS):
        mid = (low + high) / 2
        low, high = (mid, high) if _below(space, mid).volume < target else (low, mid)
    level = min((low + high) / 2, spill)
    liquid = _below(space, level)
    if len(liquid.faces) == 0 or liquid.volume <= 0:
        return None
    liquid.apply_transform(np.linalg.inv(pose))
    return Fill(liquid, level, float(liquid.volume), float(liquid.volume / world.volume))


@dataclass
class UserCavity:
    cavity: trimesh.Trimesh  # object frame
    spill: float  # world height of the opening's lowest point


def user_cavity(mesh: trimesh.Trimesh, pose: np.ndarray) -> UserCavity | str:
    """The inside of a user mesh at object-to-world `pose`, or why it has none: the largest pocket of
    its convex hull outside the mesh grown by vessels.CAVITY_GAP (the air a liquid can fill, clear of
    the wall), which must be at least MIN_CAVITY of the hull and open to the top of the hull (its
    opening: where the pocket meets the hull; its lowest point is where the liquid spills)."""
    world = mesh.copy().apply_transform(pose)
    if not world.is_watertight:
        return "not watertight, so it has no defined inside"
    hull = world.convex_hull
    try:
        air = hull.difference(_grown(world, CAVITY_GAP), engine="manifold")
    except Exception as exc:  # noqa: BLE001 - manifold3d refuses self-intersecting input in several ways
        return f"its wall cannot be offset by {CAVITY_GAP * 1000:g} mm ({type(exc).__name__})"
    pockets = [p for p in air.split(only_watertight=False) if p.volume > 0] if len(air.faces) else []
    if not pockets:
        return "no inner cavity"
    pocket = max(pockets, key=lambda p: p.volume)
    if pocket.volume < MIN_CAVITY * hull.volume:
        return f"no inner cavity (its largest pocket is {pocket.volume / hull.volume:.1%} of its hull)"
    on_hull = trimesh.proximity.closest_point(hull, pocket.vertices)[1] < 1e-6  # no sign needed: no ray test
    opening = pocket.vertices[on_hull]
    if not len(opening) or opening[:, 2].max() < pocket.bounds[1, 2] - 1e-6:
        return "no inner cavity open at the top"
    cavity = pocket.copy().apply_transform(np.linalg.inv(pose))
    return UserCavity(cavity, float(opening[:, 2].min()))


def add_bubbles(filled: Fill, count: int, radius: tuple[float, float], rng: np.random.Generator) -> tuple[Fill, int]:
    """The liquid with up to `count` spherical air bubbles cut out of it, each BUBBLE_GAP inside the
    liquid and clear of the others; most cling (the spot nearest the surface that fits: on the glass,
    a piece, under the free surface), the rest float anywhere. (the liquid, bubbles placed)."""
    packing, placed = Packing(filled.mesh, rng, BUBBLE_CANDIDATES), []
    for _ in range(count):
        r = uniform(rng, radius)
        fits = packing.fits(r + BUBBLE_GAP)
        if not len(fits):
            break
        k = fits[np.argmin(packing.room[fits])] if rng.uniform() < CLINGING else fits[rng.integers(len(fits))]
        placed.append((packing.points[k], r))
        packing.place(packing.points[k], r)
    if not placed:
        return filled, 0
    spheres = trimesh.util.concatenate(
        [trimesh.creation.icosphere(subdivisions=2, radius=r).apply_translation(c) for c, r in placed]
    )
    liquid = filled.mesh.difference(spheres, engine="manifold")
    cavity_volume = filled.volume / filled.fill
    return Fill(liquid, filled.level_z, float(liquid.volume), float(liquid.volume / cavity_volume)), len(placed)


def _grown(mesh: trimesh.Trimesh, gap: float) -> trimesh.Trimesh:
    """The closed mesh with every vertex moved `gap` out along its normal (a thin shell's offset)."""
    return trimesh.Trimesh(mesh.vertices + gap * mesh.vertex_normals, mesh.faces, process=False)


def liquid_material(name: str, kind: LiquidType, rng: np.random.Generator) -> Material:
    """A dielectric with the type's IOR, absorption tint and density, and its scattering (milk)."""
    colour = [uniform(rng, r) for r in kind.color]
    return Material(
        name=f"liquid_{name}",
        transparent=True,
        material_class="liquid",
        base_color=colour,
        roughness=0.0,
        ior=uniform(rng, kind.ior),
        transmission=1.0,
        absorption_density=uniform(rng, kind.absorption_density),
        scattering_density=uniform(rng, kind.scattering_density),
    )
