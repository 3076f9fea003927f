"""Recipe + (scene, view) index -> SceneDescription. Pure numpy/trimesh, no bpy.

Meshes and procedural HDRs are content-named files; the caller passes the `store` that
writes them (into a dataset folder) or only names them (for dry runs and tests).
One module on purpose: a scene's draws come from one stream in a fixed order, and one module
read top to bottom is how that order (and so reproducibility) is reviewed.
"""

from __future__ import annotations

import colorsys
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Protocol

import numpy as np
import trimesh

from generator.recipe import Markers, Recipe
from generator.rng import Stream, pick_weighted, render_seed, rng_for, uniform
from generator.scene import assets
from generator.scene.description import (
    Camera,
    Caustics,
    Distortion,
    EnvironmentMap,
    FramingRecord,
    Housing,
    ImageTexture,
    Light,
    Material,
    RenderParams,
    SceneDescription,
    SceneObject,
    Texture,
    Water,
    sample_key,
)
from generator.scene.layout import clutter, physics, placement
from generator.scene.objects import contents, liquids
from generator.scene.objects.meshes import MeshError, list_mesh_files, load_user_mesh
from generator.scene.objects.vessels import VESSEL_KINDS, make_vessel
from generator.scene.set import environments, markers, room, surfaces
from generator.scene.view import framing
from generator.scene.view.camera import intrinsics, look_at

LYING_KINDS = ("bottle", "beaker", "vase", "jar", "flask")  # kinds that plausibly rest on their side


class AssetStore(Protocol):
    def mesh(self, mesh: trimesh.Trimesh, face_part: np.ndarray) -> str: ...
    def environment(self, params: dict) -> str: ...
    def environment_file(self, path: Path) -> str: ...
    def texture_file(self, path: Path) -> str: ...


@dataclass
class SceneBuild:
    """The view-independent part of a scene: objects, environment, and what was dropped."""

    scene_index: int
    objects: list[SceneObject]
    environment: EnvironmentMap
    bounds: np.ndarray  # (2,3) world AABB of the placed objects (table excluded)
    dropped: list[str] = field(default_factory=list)
    markers: dict | None = None  # the pose plate's meta.json entry (recipe `markers.enabled`)
    water: Water | None = None  # recipe `underwater.enabled`
    # framing (recipe camera.framing): the framed objects' bounding sphere (the plate's too) and a
    # fixed sample of the transparent surfaces, world coordinates; both only while framing is on
    sphere: tuple[np.ndarray, float] | None = None
    glass_points: np.ndarray | None = None
    placement: dict | None = None  # recipe placement.mode drop / pile: how the physics went (meta.json)
    lights: list[Light] = field(default_factory=list)  # recipe lights
    room: dict | None = None  # recipe room.enabled: the room's record (meta.json)


def _i(rng, r) -> int:
    return int(rng.integers(r[0], r[1] + 1))


def _colour(rng, sat=(0.2, 0.9), val=(0.2, 0.9)) -> list[float]:
    return list(colorsys.hsv_to_rgb(float(rng.uniform()), uniform(rng, sat), uniform(rng, val)))


def _pick(rng, items):
    return items[int(rng.integers(len(items)))]


def _weighted_choice(rng, weights: dict[str, float]) -> str:
    """One key of `weights`, with probability proportional to its weight (in the dict's order)."""
    names = list(weights)
    w = np.array([weights[n] for n in names], float)
    return names[rng.choice(len(names), p=w / w.sum())]


def transparent_material(recipe: Recipe, rng) -> Material:
    classes = recipe.transparent.classes
    name = _weighted_choice(rng, {n: classes[n].weight for n in sorted(classes)})
    c = classes[name]
    tint = colorsys.hsv_to_rgb(float(rng.uniform()), uniform(rng, c.tint_saturation), 1.0)
    return Material(
        name=f"{name}",
        transparent=True,
        material_class=name,
        base_color=list(tint),
        ior=uniform(rng, c.ior),
        transmission=uniform(rng, c.transmission),
        roughness=uniform(rng, c.roughness),
        absorption_density=uniform(rng, c.absorption_density),
    )


def part_material(part: str, rng) -> Material:
    """Opaque parts of a mixed-material object: caps, labels, bases, blocks."""
    return Material(
        name=part,
        transparent=False,
        material_class="painted",
        base_color=_colour(rng),
        roughness=float(rng.uniform(0.2, 0.8)),
        metallic=0.0,
    )


def opaque_target(recipe: Recipe) -> Material:
    t = recipe.opaque_target
    return Material(
        name="opaque_target",
        transparent=False,
        material_class="metal",
        base_color=list(t.color),
        metallic=1.0,
        roughness=t.roughness,
    )


def _user_mesh_unit(path: str) -> trimesh.Trimesh:
    loaded = _load_user_mesh_once(path)
    if isinstance(loaded, MeshError):
        raise loaded
    return loaded


@lru_cache(maxsize=256)
def _load_user_mesh_once(path: str) -> trimesh.Trimesh | MeshError:
    """The unit-size mesh, or why it is unusable: a broken or refused file is read once per process."""
    try:
        return load_user_mesh(Path(path), 1.0)
    except MeshError as err:
        return err


def _user_rest_rotation(mesh: trimesh.Trimesh, source: dict, rng) -> np.ndarray:
    try:
        return placement.stable_rotation(mesh, rng)
    except Exception as exc:  # noqa: BLE001 - qhull/trimesh raise many types on odd geometry
        raise MeshError(source["path"], f"no rest pose ({type(exc).__name__}: {exc})") from None


def _user_files(recipe: Recipe) -> list[Path]:
    return [p for folder in recipe.transparent.mesh_folders for p in list_mesh_files(folder)]


def _transparent_object(recipe: Recipe, rng, user_files: list[Path]):
    """(mesh, face_part, parts, category, source, cavity) of one transparent object (cavity: a vessel's
    inside, for liquids; None for a user mesh)."""
    t = recipe.transparent
    size = uniform(rng, t.height)
    if user_files and (not t.kinds or rng.uniform() < t.user_mesh_probability):
        path = _pick(rng, user_files)
        mesh = _user_mesh_unit(str(path)).copy()
        mesh.apply_scale(size)
        return mesh, np.zeros(len(mesh.faces), np.uint8), ["body"], "user", {"path": str(path), "size": size}, None
    kind = _pick(rng, t.kinds)
    vessel = make_vessel(
        kind, rng, height=size, wall_thickness=uniform(rng, t.wall_thickness), decorations=dict(t.decorations)
    )
    return vessel.mesh, vessel.face_part, vessel.parts, kind, vessel.params, vessel.cavity


def _distractor(recipe: Recipe, rng):
    d = recipe.distractors
    shape, size = _pick(rng, d.shapes), uniform(rng, d.size)
    # an opaque vessel, e.g. the opaque plastic bottles of "Depth Estimation for Picking Transparent Objects"
    if shape in VESSEL_KINDS:
        mesh = make_vessel(shape, rng, height=size, wall_thickness=0.003).mesh
    elif shape == "box":
        mesh = trimesh.creation.box(extents=size * rng.uniform(0.4, 1.0, 3))
    elif shape == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size * rng.uniform(0.2, 0.5), height=size, sections=48)
    elif shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=size / 2)
    elif shape == "cone":
        mesh = trimesh.creation.cone(radius=size * rng.uniform(0.25, 0.5), height=size, sections=48)
    else:
        mesh = trimesh.creation.torus(
            major_radius=size * 0.35, minor_radius=size * 0.12, major_sections=48, minor_sections=24
        )
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    metallic = bool(rng.uniform() < d.metallic_probability)
    material = Material(
        name=f"distractor_{shape}",
        transparent=False,
        material_class="metal" if metallic else "diffuse_glossy",
        base_color=_colour(rng),
        metallic=float(metallic),
        roughness=uniform(rng, d.roughness),
    )
    return mesh, shape, material


def _table(recipe: Recipe, rng) -> tuple[trimesh.Trimesh, Material]:
    side = uniform(rng, recipe.table.size)
    mesh = trimesh.creation.box(extents=[side, side, 0.03])
    mesh.apply_translation([0, 0, -0.015])  # top face at z = 0
    texture = Texture(
        pattern=_pick(rng, recipe.table.textures),
        color_a=_colour(rng, (0, 0.6)),
        color_b=_colour(rng, (0, 0.6)),
        scale=float(rng.uniform(2, 30)),
        distortion=float(rng.uniform(0, 5)),
    )
    return mesh, Material(
        name="table",
        transparent=False,
        material_class="table",
        base_color=texture.color_a,
        roughness=uniform(rng, recipe.table.roughness),
        texture=texture,
    )


def _environment(recipe: Recipe, rng, store: AssetStore) -> EnvironmentMap:
    e = recipe.environment
    pools = {
        "blender": (e.blender_weight, environments.blender_hdris()),
        "procedural": (e.procedural_weight, None),
        "folder": (e.folder_weight, environments.folder_hdris(e.folders) if e.folders else ()),
    }
    names = [n for n, (w, files) in pools.items() if w > 0 and (files is None or len(files))]
    if not names:
        raise MeshError("<environment>", "no HDR available: bpy's studio lights missing and procedural weight 0")
    source = _weighted_choice(rng, {n: pools[n][0] for n in names})
    rotation, strength = uniform(rng, e.rotation_deg), uniform(rng, e.strength)
    if source == "procedural":
        params = environments.sample_procedural_params(rng)
        path = store.environment(params)
        return EnvironmentMap(
            source=source, name=Path(path).stem, path=path, rotation_deg=rotation, strength=strength, params=params
        )
    path = _pick(rng, pools[source][1])
    # stored portably: bpy's maps by catalog name, a user's map as the dataset's own copy
    ref = environments.catalog_reference(path) if source == "blender" else store.environment_file(path)
    return EnvironmentMap(
        source=source,
        name=path.name,
        path=ref,
        rotation_deg=rotation,
        strength=strength,
        sha256=environments.file_sha256(path),
    )


def sample_scene(recipe: Recipe, scene_index: int, store: AssetStore) -> SceneBuild:
    """Objects, poses, materials and environment of scene `scene_index` (deterministic).

    The scene stream's draws, in this order: the candidates, their poses (with the table and the
    plate), and last, after the parts with streams of their own (physics, contents, liquids, the
    set, water), the environment. Reorder nothing here: every dataset's scenes would change."""
    rng = rng_for(recipe.seed, scene_index, Stream.SCENE)
    dropped: list[str] = []
    candidates = _candidates(recipe, rng, dropped)
    placed = _place(recipe, scene_index, rng, candidates)
    framed_scene = framing.enabled(recipe.camera.framing)
    objects, corners, glass, vessels = _objects(recipe, store, candidates, placed.poses, framed_scene, dropped)
    solids: dict[int, list[trimesh.Trimesh]] = {}  # vessel id -> its solid contents, world frame
    if recipe.contents.probability > 0:
        objects += _contents(recipe, scene_index, store, vessels, len(objects) + 1, solids, dropped)
    if recipe.liquids.probability > 0:
        objects += _liquids(recipe, scene_index, store, vessels, len(objects) + 1, solids, dropped)
    marker_meta, plate_points, the_set = _set_pieces(recipe, scene_index, store, objects, placed)
    bounds = np.array([[-0.05, -0.05, 0], [0.05, 0.05, 0.1]]) if not corners else np.concatenate(corners)
    bounds = np.stack([bounds.min(0), bounds.max(0)])
    water = sample_water(recipe, scene_index, bounds) if recipe.underwater.enabled else None
    environment = _environment(recipe, rng, store)
    framed = corners + plate_points
    return SceneBuild(
        scene_index=scene_index,
        objects=objects,
        environment=environment,
        bounds=bounds,
        dropped=dropped,
        markers=marker_meta,
        water=water,
        sphere=framing.bounding_sphere(np.concatenate(framed)) if framed_scene and framed else None,
        glass_points=np.concatenate(glass) if glass else np.zeros((0, 3)),
        placement=placed.record,
        lights=the_set.lights,
        room=the_set.room.record if the_set.room else None,
    )


@dataclass(frozen=True)
class Candidate:
    """An object drawn for the table, before it is placed: its mesh (object frame, base at z = 0)
    with a part index per face, its materials (one per part) and the rotation it rests in."""

    mesh: trimesh.Trimesh
    face_part: np.ndarray
    parts: list[str]
    category: str  # a vessel kind, "user", or a distractor shape
    source: dict  # the SceneObject's `source`: vessel parameters, a user mesh's path and size
    materials: list[Material]
    rotation: np.ndarray  # (3,3) rest rotation, before the yaw (rest) or the drop (drop / pile)
    cavity: trimesh.Trimesh | None  # a vessel's inside, for contents and liquids (None: no vessel)


def _candidates(recipe: Recipe, rng, dropped: list[str]) -> list[Candidate]:
    """The transparent objects, then the distractors, from the scene stream. A broken user mesh is
    left out, its path and reason in `dropped`."""
    user_files = _user_files(recipe) if recipe.transparent.user_mesh_probability > 0 else []
    candidates = []
    for _ in range(_i(rng, recipe.transparent.count)):
        try:
            candidates.append(_transparent_candidate(recipe, rng, user_files))
        except MeshError as err:
            dropped.append(str(err))
    for _ in range(_i(rng, recipe.distractors.count)):
        candidates.append(_distractor_candidate(recipe, rng))
    return candidates


def _transparent_candidate(recipe: Recipe, rng, user_files: list[Path]) -> Candidate:
    """A user mesh in a drawn rest pose, or a vessel standing (lying, for LYING_KINDS, with
    transparent.lying_probability), with its materials. MeshError: a broken user mesh."""
    mesh, face_part, parts, category, source, cavity = _transparent_object(recipe, rng, user_files)
    if category == "user":
        rotation = _user_rest_rotation(mesh, source, rng)
    else:
        lying = category in LYING_KINDS and rng.uniform() < recipe.transparent.lying_probability
        rotation = placement.lying() if lying else np.eye(3)
    materials = [transparent_material(recipe, rng)] + [part_material(p, rng) for p in parts[1:]]
    return Candidate(
        mesh=mesh,
        face_part=face_part,
        parts=parts,
        category=category,
        source=source,
        materials=materials,
        rotation=rotation,
        cavity=cavity,
    )


def _distractor_candidate(recipe: Recipe, rng) -> Candidate:
    """An opaque distractor, one part; a cylinder lies on its side three times in ten."""
    mesh, shape, material = _distractor(recipe, rng)
    rotation = placement.lying() if shape == "cylinder" and rng.uniform() < 0.3 else np.eye(3)
    return Candidate(
        mesh=mesh,
        face_part=np.zeros(len(mesh.faces), np.uint8),
        parts=["body"],
        category=shape,
        source={},
        materials=[material],
        rotation=rotation,
        cavity=None,
    )


@dataclass
class _Placement:
    """The table (and the pose plate on it), and where each candidate stands: its object_to_world,
    or None and the reason (in `dropped`) it found no place. Drop / pile add the container (if
    drawn) and their meta.json record."""

    table_mesh: trimesh.Trimesh
    table_material: Material
    poses: list[tuple[np.ndarray | None, str]]
    plate: markers.Plate | None = None
    plate_to_world: np.ndarray | None = None
    container: clutter.Container | None = None
    record: dict | None = None


def _place(recipe: Recipe, scene_index: int, rng, candidates: list[Candidate]) -> _Placement:
    """The candidates' poses. Scene-stream draws in this order: the yaws (placement.mode rest), the
    table, the plate's yaw (markers), the footprints (rest); drop / pile settle from the physics
    stream instead of drawing yaws and footprints."""
    physical = recipe.placement.mode != "rest"
    posed = (
        []
        if physical
        else [
            placement.pose_footprint(np.asarray(c.mesh.vertices), placement.yaw(rng.uniform(0, 2 * np.pi)) @ c.rotation)
            for c in candidates
        ]
    )
    table_mesh, table_material = _table(recipe, rng)
    table_half = float(table_mesh.extents[0]) / 2
    plate, plate_to_world = None, None
    if recipe.markers.enabled:  # objects stand on the plate (inside its marker ring), plate on the table
        plate = _plate(recipe.markers.model_dump_json())
        plate_to_world = np.eye(4)
        plate_to_world[:3, :3] = placement.yaw(np.radians(uniform(rng, recipe.markers.yaw_deg)))
        table_half = plate.free_half
    if physical:
        container, outcome = _settle(recipe, scene_index, candidates, table_mesh, plate, plate_to_world)
        poses = [
            (m, f"scene {scene_index}: {c.category}: {why}")
            for c, m, why in zip(candidates, outcome.poses, outcome.reasons, strict=True)
        ]
        return _Placement(table_mesh, table_material, poses, plate, plate_to_world, container, outcome.record)
    spots = placement.place_footprints([p.radius for p in posed], rng, table_half)
    on_plate = None
    if plate is not None:
        on_plate = plate_to_world @ trimesh.transformations.translation_matrix([0, 0, plate.thickness])
    poses = []
    for c, pose, xy in zip(candidates, posed, spots, strict=True):
        if xy is None:
            poses.append((None, f"scene {scene_index}: {c.category}: no free spot on the table"))
            continue
        m = placement.object_to_world(pose, xy)
        poses.append((m if on_plate is None else on_plate @ m, ""))
    return _Placement(table_mesh, table_material, poses, plate, plate_to_world)


def _objects(recipe: Recipe, store: AssetStore, candidates, poses, framed_scene: bool, dropped: list[str]):
    """The placed candidates as SceneObjects (ids from 1, candidate order); one without a pose goes to
    `dropped`. Also returns their world vertices (the scene's bounds and framed sphere), their
    transparent surface samples (framing's min_visible; only while framing is on) and the vessels
    contents and liquids fill: (object, cavity, mesh), a user mesh's cavity found when filled."""
    objects, corners, glass, vessels = [], [], [], []
    for c, (m, reason) in zip(candidates, poses, strict=True):
        if m is None:
            dropped.append(reason)
            continue
        obj = SceneObject(
            id=len(objects) + 1,
            name=f"{c.category}_{len(objects) + 1}",
            category=c.category,
            transparent=any(mat.transparent for mat in c.materials),
            mesh=store.mesh(c.mesh, c.face_part),
            object_to_world=m.tolist(),
            parts=c.parts,
            materials=c.materials,
            source=c.source,
        )
        objects.append(obj)
        corners.append(trimesh.transform_points(c.mesh.vertices, m))
        if c.cavity is not None or (c.category == "user" and recipe.liquids.user_meshes):
            vessels.append((obj, c.cavity, c.mesh))
        if framed_scene and obj.transparent:
            glass.append(trimesh.transform_points(_glass_sample(c.mesh, c.face_part, c.materials), m))
    return objects, corners, glass, vessels


def _set_pieces(recipe: Recipe, scene_index: int, store: AssetStore, objects: list[SceneObject], placed: _Placement):
    """The set's SceneObjects, appended to `objects`: the pose plate, the container, the table (its
    library surface, legs in a room, from the SET stream) and the room. Returns the plate's meta.json
    entry, its world vertices (framed with the objects) and the drawn set (its lights and room)."""
    marker_meta, plate_points = None, []
    plate, plate_to_world = placed.plate, placed.plate_to_world
    if plate is not None:
        texture = assets.store_texture(store, plate.png)
        mesh = markers.plate_mesh(plate)
        plate_points.append(trimesh.transform_points(mesh.vertices, plate_to_world))
        sx, sy = plate.size
        material = Material(
            name="marker_plate",
            transparent=False,
            material_class="marker_plate",
            base_color=[1.0, 1.0, 1.0],
            roughness=0.6,
            image=ImageTexture(path=texture, extent=[-sx / 2, -sy / 2, sx / 2, sy / 2]),
        )
        objects.append(
            _set_piece(objects, store, "marker_plate", "marker_plate", mesh, [material], pose=plate_to_world)
        )
        marker_meta = markers.plate_meta(recipe.markers.dictionary, plate, plate_to_world, len(objects), texture)
    container = placed.container
    if container is not None:
        mesh = container.mesh()
        source = {"kind": container.kind, "inner_half": list(container.inner_half)}
        name = f"container_{container.kind}"
        objects.append(_set_piece(objects, store, name, "container", mesh, [container.material], source=source))
    the_set = _set(recipe, scene_index, store, placed.table_mesh, placed.table_material)
    objects.append(_set_piece(objects, store, "table", "table", the_set.table_mesh, [the_set.table_material]))
    if the_set.room is not None:
        built = the_set.room
        objects.append(
            _set_piece(objects, store, "room", "room", built.mesh, built.materials, built.parts, built.face_part)
        )
    return marker_meta, plate_points, the_set


def _contents(recipe: Recipe, scene_index: int, store: AssetStore, vessels, first_id: int, solids, dropped):
    """Solid contents dropped into the (settled) vessels, from the scene's SOLIDS stream: each vessel
    holds one drawn kind with contents.probability. Fills `solids` (vessel id -> world meshes, which
    the liquid then fills around) and `dropped` (pieces that found no room or fell out)."""
    rng, settings, out = rng_for(recipe.seed, scene_index, Stream.SOLIDS), recipe.contents, []
    for vessel, cavity, mesh in vessels:
        if cavity is None or rng.uniform() >= settings.probability:  # user meshes hold liquid only
            continue
        pieces, missing = contents.fill_vessel(mesh, cavity, np.asarray(vessel.object_to_world), settings, rng)
        dropped += [f"scene {scene_index}: {vessel.name}: {why}" for why in missing]
        for piece in pieces:
            solids.setdefault(vessel.id, []).append(piece.mesh.copy().apply_transform(piece.object_to_world))
            out.append(
                SceneObject(
                    id=first_id + len(out),
                    name=f"{piece.kind}_{first_id + len(out)}",
                    category=piece.kind,
                    transparent=False,
                    mesh=store.mesh(piece.mesh, np.zeros(len(piece.mesh.faces), np.uint8)),
                    object_to_world=piece.object_to_world.tolist(),
                    parts=["body"],
                    materials=[piece.material],
                    source={"vessel": vessel.id, "kind": piece.kind, "size": round(piece.size, 6)},
                    inside=vessel.id,
                    reaches_out=piece.reaches_out,
                )
            )
    return out


def _liquids(recipe: Recipe, scene_index: int, store: AssetStore, vessels, first_id: int, solids, dropped):
    """Liquid in the (settled) vessels, from the scene's CONTENT stream: each vessel holds liquid with
    liquids.probability, filled to a drawn share of its cavity around its solid contents, the surface
    level in the world. A user mesh's cavity is found from the mesh; one without is in `dropped`."""
    rng, settings, out = rng_for(recipe.seed, scene_index, Stream.CONTENT), recipe.liquids, []
    for vessel, cavity, mesh in vessels:
        if rng.uniform() >= settings.probability:
            continue
        kind = pick_weighted(rng, settings.types)
        material = liquids.liquid_material(kind, settings.types[kind], rng)
        pose, spill = np.asarray(vessel.object_to_world), None
        if cavity is None:  # a user mesh
            found = liquids.user_cavity(mesh, pose)
            if isinstance(found, str):
                dropped.append(f"scene {scene_index}: {vessel.source['path']}: holds no liquid: {found}")
                continue
            cavity, spill = found.cavity, found.spill
        filled = liquids.fill_cavity(cavity, pose, uniform(rng, settings.fill), solids.get(vessel.id, []), spill)
        if filled is None:
            continue
        bubbles = {}
        if settings.bubbles[1] > 0:  # drawn only when asked: the stream of recipes without stays as it was
            count = int(rng.integers(settings.bubbles[0], settings.bubbles[1] + 1))
            filled, placed = liquids.add_bubbles(filled, count, settings.bubble_radius, rng)
            bubbles = {"bubbles": placed}
        out.append(
            SceneObject(
                id=first_id + len(out),
                name=f"liquid_{vessel.id}",
                category="liquid",
                transparent=True,
                mesh=store.mesh(filled.mesh, np.zeros(len(filled.mesh.faces), np.uint8)),
                object_to_world=vessel.object_to_world,
                parts=["body"],
                materials=[material],
                source={
                    "vessel": vessel.id,
                    "type": kind,
                    "fill": round(filled.fill, 6),
                    "level_z": round(filled.level_z, 7),
                    "volume_ml": round(filled.volume * 1e6, 3),
                    **bubbles,
                },
                inside=vessel.id,
            )
        )
    return out


def _set_piece(
    objects, store, name, category, mesh, materials, parts=("body",), face_part=None, pose=None, source=None
) -> SceneObject:
    """A SceneObject of the set (plate, container, table, room): opaque, world-frame mesh unless `pose`."""
    return SceneObject(
        id=len(objects) + 1,
        name=name,
        category=category,
        transparent=False,
        mesh=store.mesh(mesh, np.zeros(len(mesh.faces), np.uint8) if face_part is None else face_part),
        object_to_world=(np.eye(4) if pose is None else pose).tolist(),
        parts=list(parts),
        materials=materials,
        source=source or {},
    )


@dataclass
class _Set:
    table_mesh: trimesh.Trimesh
    table_material: Material
    room: room.RoomBuild | None
    lights: list[Light]


def _set(recipe: Recipe, scene_index: int, store: AssetStore, table_mesh, table_material) -> _Set:
    """The table's library surface, the room (the table then stands on legs) and the lights, from
    the scene's SET stream: with all three off nothing is drawn and the table is as it was."""
    rng = rng_for(recipe.seed, scene_index, Stream.SET)
    if recipe.table.surface == "library":
        drawn = surfaces.sample_surface(rng, "table", recipe.surfaces, store)
        table_material = drawn.model_copy(update={"name": "table"})
    built = room.sample_room(recipe, rng, store) if recipe.room.enabled else None
    if built is not None:
        legs = room.table_legs(float(table_mesh.extents[0]), float(table_mesh.extents[2]), built.record["table_height"])
        table_mesh = trimesh.util.concatenate([table_mesh, legs])
    lights = room.sample_lights(recipe.lights, rng, built.record if built else None)
    return _Set(table_mesh, table_material, built, lights)


def _settle(
    recipe: Recipe, scene_index: int, candidates: list[Candidate], table_mesh, plate, plate_to_world
) -> tuple[clutter.Container | None, clutter.Outcome]:
    """Physics placement (placement.mode drop / pile) from the scene's PHYSICS stream: the container
    (if drawn), then clutter.drop. Returns the container (None: none drawn) and the drop's outcome."""
    settings = recipe.placement
    rng = rng_for(recipe.seed, scene_index, Stream.PHYSICS)
    bodies = [clutter.body(c.mesh, c.category) for c in candidates]
    side = float(table_mesh.extents[0])
    table = physics.Box(
        (side / 2, side / 2, physics.TABLE_DEPTH / 2), clutter.translation(0, 0, -physics.TABLE_DEPTH / 2)
    )
    supports, floor_z, free, origin = [(table, table_mesh)], 0.0, (side / 2, side / 2), np.eye(4)
    container = None
    if plate is not None:
        mesh = markers.plate_mesh(plate).apply_transform(plate_to_world)
        pose = plate_to_world @ clutter.translation(0, 0, plate.thickness / 2)
        supports.append((physics.Box((plate.size[0] / 2, plate.size[1] / 2, plate.thickness / 2), pose), mesh))
        floor_z, free, origin = plate.thickness, (plate.free_half, plate.free_half), plate_to_world
    elif bodies and rng.uniform() < settings.container.probability:
        kind = _pick(rng, settings.container.kinds)
        container = clutter.sample_container(kind, rng, [clutter.radius(b) for b in bodies])
        floor_z, free = container.floor_z, container.inner_half
    outcome = clutter.drop(bodies, settings, rng, supports, floor_z, free, origin, container)
    return container, outcome


GLASS_POINTS = 256  # surface points per transparent object that framing's min_visible counts


def _glass_sample(mesh: trimesh.Trimesh, face_part: np.ndarray, materials: list[Material]) -> np.ndarray:
    """Area-uniform points on an object's transparent faces (object frame). A fixed seed: the same
    mesh gives the same points, and the scene's random stream is left alone."""
    transparent = np.array([mat.transparent for mat in materials])[face_part]
    points, _ = trimesh.sample.sample_surface(mesh, GLASS_POINTS, face_weight=mesh.area_faces * transparent, seed=0)
    return np.asarray(points)


def sample_water(recipe: Recipe, scene_index: int, bounds: np.ndarray) -> Water:
    """The water volume of a scene: a box up to above the highest camera the recipe allows. Its own
    random stream, so turning water on leaves the rest of the scene unchanged."""
    u = recipe.underwater
    rng = rng_for(recipe.seed, scene_index, Stream.WATER)
    name = _weighted_choice(rng, {n: u.waters[n].weight for n in sorted(u.waters)})
    w = u.waters[name]
    turbidity = uniform(rng, w.turbidity)
    centre = bounds.mean(0)
    reach = recipe.camera.distance[1] + 3 * recipe.camera.look_at_jitter
    top = centre[2] + reach * np.sin(np.radians(recipe.camera.elevation_deg[1])) + uniform(rng, u.depth_above_camera_m)
    # far enough that looking along or below the floor ends in the water's own colour (in-scattered
    # light), not in the environment map behind a thin layer of water
    half = max(10.0 * reach, 50.0)
    caustics = None
    if rng.uniform() < u.caustics.probability:
        c = u.caustics
        height = top - 0.05
        caustics = Caustics(
            position=[float(centre[0]), float(centre[1]), float(height)],
            power_w=uniform(rng, c.power_w),
            scale=float(height / uniform(rng, c.cell_m)),
            sharpness=uniform(rng, c.sharpness),
            offset=rng.uniform(0, 100, 3).tolist(),
        )
    return Water(
        name=name,
        ior=u.ior,
        absorption=list(w.absorption),
        scattering=[s * turbidity for s in w.scattering],
        turbidity=turbidity,
        anisotropy=w.anisotropy,
        box_min=[float(centre[0] - half), float(centre[1] - half), float(-half)],
        box_max=[float(centre[0] + half), float(centre[1] + half), float(top)],
        caustics=caustics,
    )


@lru_cache(maxsize=8)
def _plate(settings_json: str) -> markers.Plate:
    return markers.make_plate(Markers.model_validate_json(settings_json))


def sample_camera(recipe: Recipe, build: SceneBuild, view_index: int) -> Camera:
    rng = rng_for(recipe.seed, build.scene_index, view_index, Stream.VIEW)
    if not framing.enabled(recipe.camera.framing):
        return _drawn_view(recipe, build, rng)
    return _framed_view(recipe, build, rng)


def _drawn_view(recipe: Recipe, build: SceneBuild, rng) -> Camera:
    """The camera without framing: distance drawn from camera.distance, aimed at the objects' box."""
    c, r = recipe.camera, recipe.render
    centre = build.bounds.mean(0)
    target = centre + rng.normal(0, c.look_at_jitter, 3) if c.look_at_jitter > 0 else centre
    distance = uniform(rng, c.distance)
    el, az = np.radians(uniform(rng, c.elevation_deg)), np.radians(uniform(rng, c.azimuth_deg))
    eye = target + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    focal = uniform(rng, c.focal_mm)
    K = intrinsics(r.width, r.height, focal, c.sensor_width_mm)
    return Camera(
        width=r.width,
        height=r.height,
        focal_mm=focal,
        sensor_width_mm=c.sensor_width_mm,
        K=K.tolist(),
        cam_to_world=look_at(eye, target).tolist(),
        distortion=Distortion(model=c.distortion.model, coeffs=list(c.distortion.coeffs)),
        housing=_housing(recipe),
    )


def _framed_view(recipe: Recipe, build: SceneBuild, rng) -> Camera:
    """Draw views from the view's stream until one meets camera.framing's minimums (at most
    1 + max_redraws draws); the first that does, else the best one drawn, is kept and its record
    attached. Without `fill` each draw is exactly _drawn_view's."""
    settings = recipe.camera.framing
    centre, radius = build.sphere if build.sphere is not None else framing.bounding_sphere(build.bounds)
    best = None
    for draw in range(settings.max_redraws + 1):
        if settings.fill is None:
            camera, fill, clamped = _drawn_view(recipe, build, rng), None, False
        else:
            camera, fill, clamped = _filled_view(recipe, rng, centre, radius)
        distance = float(np.linalg.norm(np.asarray(camera.cam_to_world)[:3, 3] - centre))
        achieved = framing.fill_at(camera, radius, distance)
        visible = framing.visible_share(camera, build.glass_points)
        in_view = framing.markers_in_view(camera, build.markers)
        met, closeness = framing.score(framing.fill_in_range(achieved, settings.fill), visible, in_view, settings)
        if best is None or (met, closeness) > best[0]:
            record = FramingRecord(
                fill=fill,
                fill_achieved=achieved,
                distance=distance,
                radius=radius,
                clamped=clamped,
                visible=visible,
                markers_in_view=in_view,
                redraws=0,
                kept=draw,
                met=met,
            )
            best = ((met, closeness), camera, record)
        if met:
            break
    _, camera, record = best
    if not record.met:
        warnings.warn(
            "camera.framing: a view met the framing minimums in none of its 1 + max_redraws draws; kept "
            "the best (meta.json framing.met: false)",
            RuntimeWarning,
            stacklevel=2,
        )
    return camera.model_copy(update={"framing": record.model_copy(update={"redraws": draw})})


def _filled_view(recipe: Recipe, rng, centre: np.ndarray, radius: float) -> tuple[Camera, float, bool]:
    """One framed draw, in _drawn_view's order with the fill drawn in the distance's place: the camera
    at the distance from the sphere's centre where the sphere spans the fill of the image height
    (clamped to camera.distance), aimed at the centre plus look_at_jitter."""
    c, r = recipe.camera, recipe.render
    target = centre + rng.normal(0, c.look_at_jitter, 3) if c.look_at_jitter > 0 else centre
    fill = uniform(rng, c.framing.fill)
    el, az = np.radians(uniform(rng, c.elevation_deg)), np.radians(uniform(rng, c.azimuth_deg))
    focal = uniform(rng, c.focal_mm)
    camera = Camera(
        width=r.width,
        height=r.height,
        focal_mm=focal,
        sensor_width_mm=c.sensor_width_mm,
        K=intrinsics(r.width, r.height, focal, c.sensor_width_mm).tolist(),
        cam_to_world=np.eye(4).tolist(),
        distortion=Distortion(model=c.distortion.model, coeffs=list(c.distortion.coeffs)),
        housing=_housing(recipe),
    )
    wanted = framing.distance_for_fill(camera, radius, fill)
    distance = float(np.clip(wanted, *c.distance))
    eye = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    clamped = not (c.distance[0] <= wanted <= c.distance[1])
    return camera.model_copy(update={"cam_to_world": look_at(eye, target).tolist()}), fill, clamped


def _housing(recipe: Recipe) -> Housing | None:
    u = recipe.underwater
    return Housing(ior=u.ior) if u.enabled and u.housing == "flat_port" else None


def describe(recipe: Recipe, build: SceneBuild, view_index: int) -> SceneDescription:
    index = build.scene_index * recipe.views_per_scene + view_index
    return SceneDescription(
        key=sample_key(build.scene_index, view_index),
        index=index,
        scene_index=build.scene_index,
        view_index=view_index,
        seed=recipe.seed,
        objects=build.objects,
        camera=sample_camera(recipe, build, view_index),
        environment=build.environment,
        render=RenderParams.of(
            recipe.render, seed=render_seed(recipe.seed, index), per_object="per_object" in recipe.outputs
        ),
        opaque_target=opaque_target(recipe),
        dropped=build.dropped,
        markers=build.markers,
        water=build.water,
        placement=build.placement,
        lights=build.lights,
        room=build.room,
    )


def plan(recipe: Recipe, samples: int | None = None) -> list[tuple[int, int]]:
    """The deterministic (scene, view) list: sample i is view i % V of scene i // V."""
    n = recipe.samples if samples is None else samples
    v = recipe.views_per_scene
    return [(i // v, i % v) for i in range(n)]
