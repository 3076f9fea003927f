"""Solid contents of transparent vessels: pieces dropped into a vessel with physics,
checked on the meshes with trimesh's own collision manager and containment (not the separation code
that placed them), the liquid filled around them, the scene records, and the real Cycles render
against a ray cast of the stored meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from raycast import cast_contents

from generator.recipe import CONTENT_KINDS, RecipeError, recipe_from_dict
from generator.scene import sampling
from generator.scene.assets import DatasetStore
from generator.scene.objects import contents, liquids
from generator.scene.objects.meshes import load_ply
from generator.scene.objects.vessels import make_vessel

REST_GAP = 1e-3  # a settled piece is this close to the glass or another piece (it rests on something)


def _only(kind: str, **extra):
    return recipe_from_dict({"contents": {"probability": 1.0, "kinds": {kind: extra}}}).contents


def _world(mesh: trimesh.Trimesh, pose) -> trimesh.Trimesh:
    return mesh.copy().apply_transform(np.asarray(pose))


def _intersecting(meshes: list[trimesh.Trimesh]) -> set[tuple[int, int]]:
    manager = trimesh.collision.CollisionManager()
    for k, mesh in enumerate(meshes):
        manager.add_object(str(k), mesh)
    hit, names = manager.in_collision_internal(return_names=True)
    return {tuple(sorted(int(n) for n in pair)) for pair in names} if hit else set()


@pytest.mark.parametrize("kind", CONTENT_KINDS)
@pytest.mark.parametrize("vessel_kind, tilt", [("cup", 0.0), ("jar", 0.0), ("beaker", 0.3), ("vase", 0.0)])
@pytest.mark.slow
def test_pieces_rest_inside_the_vessel_without_interpenetration(kind, vessel_kind, tilt):
    rng = np.random.default_rng(3)
    vessel = make_vessel(vessel_kind, rng, height=0.15, wall_thickness=0.003, decorations={})
    pose = trimesh.transformations.rotation_matrix(tilt, [1, 0, 0])
    pieces, missing = contents.fill_vessel(vessel.mesh, vessel.cavity, pose, _only(kind), rng)
    assert pieces, missing
    glass, inside = _world(vessel.mesh, pose), _world(vessel.cavity, pose)
    solids = [_world(p.mesh, p.object_to_world) for p in pieces]
    assert all(s.is_watertight and s.volume > 0 for s in solids)
    assert not _intersecting([glass, *solids]), "no piece cuts into the glass or another piece"
    rim = vessel.cavity.bounds[1, 2]
    for k, (piece, solid) in enumerate(zip(pieces, solids, strict=True)):
        local = trimesh.transform_points(solid.vertices, np.linalg.inv(pose))
        assert piece.reaches_out == bool(local[:, 2].max() > rim)
        if not piece.reaches_out:  # wholly in the vessel: inside the glass's cavity, up to the gap
            assert trimesh.proximity.signed_distance(inside, solid.vertices).min() > -vessel.mesh.extents.max() * 0.02
        lowest = solid.vertices[[np.argmin(solid.vertices[:, 2])]]
        assert trimesh.proximity.signed_distance(inside, lowest)[0] > -1e-3, "it rests in the vessel"
        others = [glass, *(s for j, s in enumerate(solids) if j != k)]
        manager = trimesh.collision.CollisionManager()
        for j, other in enumerate(others):
            manager.add_object(str(j), other)
        assert manager.min_distance_single(solid) < REST_GAP, f"{kind} {k} floats"
    assert all(p.kind == kind and p.material.transparent is False for p in pieces)
    if kind == "spoon":
        assert pieces[0].material.metallic == 1.0 and pieces[0].size >= 0.12 - 1e-9


@pytest.mark.slow
def test_the_liquid_fills_around_the_pieces_and_rises_by_what_they_displace():
    rng = np.random.default_rng(4)
    vessel = make_vessel("jar", rng, height=0.15, wall_thickness=0.003, decorations={})
    pose = np.eye(4)
    pieces, _ = contents.fill_vessel(vessel.mesh, vessel.cavity, pose, _only("pebble", count=[8, 8]), rng)
    solids = [_world(p.mesh, p.object_to_world) for p in pieces]
    plain = liquids.fill_cavity(vessel.cavity, pose, 0.5)
    around = liquids.fill_cavity(vessel.cavity, pose, 0.5, solids)
    assert around.mesh.is_watertight
    assert around.volume == pytest.approx(plain.volume, rel=1e-3)  # the same liquid ...
    assert around.level_z > plain.level_z + 1e-4  # ... stands higher around the pebbles
    for solid in solids:  # none of it inside a pebble: the pebbles are cut out of it
        assert not solid.contains(around.mesh.vertices).any()
        assert not around.mesh.contains(solid.vertices).any()
    assert not _intersecting([around.mesh, *solids])


def _scene(recipe, root, index=0):
    build = sampling.sample_scene(recipe, index, DatasetStore(root))
    return build, sampling.describe(recipe, build, 0)


@pytest.mark.slow
def test_scenes_link_the_pieces_to_their_vessel_and_leave_the_rest_unchanged(tmp_path):
    base = {"transparent": {"count": [3, 3], "kinds": ["cup", "jar", "beaker"], "decorations": {"cap": 0.0}}}
    with_contents = recipe_from_dict({**base, "contents": {"probability": 1.0}, "liquids": {"probability": 1.0}})
    build, desc = _scene(with_contents, tmp_path / "a")
    vessels = {o.id: o for o in desc.objects if o.category in ("cup", "jar", "beaker")}
    pieces = [o for o in desc.objects if o.category in CONTENT_KINDS]
    assert pieces and all(p.inside in vessels for p in pieces)
    for p in pieces:
        assert p.mask_id == (p.id if p.reaches_out else p.inside) and not p.transparent
        assert p.source["vessel"] == p.inside and p.source["kind"] == p.category
    stored = json.loads(desc.model_dump_json())["objects"]
    assert [o.get("reaches_out", False) for o in stored if o["category"] in CONTENT_KINDS] == [
        p.reaches_out for p in pieces
    ]
    for liquid in (o for o in desc.objects if o.category == "liquid"):  # filled around the pieces of its vessel
        verts, faces, _ = load_ply(tmp_path / "a" / liquid.mesh)
        world = _world(trimesh.Trimesh(verts, faces), liquid.object_to_world)
        for p in (p for p in pieces if p.inside == liquid.inside):
            verts, faces, _ = load_ply(tmp_path / "a" / p.mesh)
            assert not _world(trimesh.Trimesh(verts, faces), p.object_to_world).contains(world.vertices).any()
    assert all(": " in why and "scene 0" in why for why in build.dropped)
    # the SOLIDS stream is its own: the scene without contents has the same vessels, poses and liquids types
    _, plain = _scene(recipe_from_dict({**base, "liquids": {"probability": 1.0}}), tmp_path / "b")
    same = [(o.category, o.object_to_world) for o in plain.objects if o.category not in ("liquid", "table")]
    assert same == [
        (o.category, o.object_to_world) for o in desc.objects if o.category not in (*CONTENT_KINDS, "liquid", "table")
    ]
    assert [o.materials for o in plain.objects if o.category == "liquid"] == [
        o.materials for o in desc.objects if o.category == "liquid"
    ]
    _, again = _scene(with_contents, tmp_path / "c")
    assert again.model_dump_json() == desc.model_dump_json()  # seeded


@pytest.mark.parametrize(
    "settings, field",
    [
        ({"probability": 1.5}, "contents.probability"),
        ({"kinds": {}}, "contents.kinds"),
        ({"kinds": {"marble": {}}}, "contents.kinds.marble.[key]"),
        ({"kinds": {"pill": {"weight": 0}}}, "contents.kinds"),
        ({"kinds": {"bean": {"count": [0, 4]}}}, "contents.kinds.bean.count"),
        ({"kinds": {"pebble": {"size": [-0.01, 0.02]}}}, "contents.kinds.pebble.size"),
        ({"max_seconds": 0}, "contents.max_seconds"),
    ],
)
def test_bad_content_settings_name_the_field(settings, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"contents": settings})
    assert field in [p[0] for p in err.value.problems], err.value


# -- the real Cycles ---------------------------------------------------------------------------


def test_solid_contents_render_and_match_the_ray_cast(rendered_contents):
    _, root, samples = rendered_contents
    seen, pieces_seen = 0, 0
    for s in samples:
        meta, mask = s["meta"], s["mask_content"]
        objects = {o["id"]: o for o in meta["objects"]}
        reference, depth_content, _ = cast_contents(root, meta)
        either = (mask > 0) | (reference > 0)
        if either.sum() < 20:
            continue
        seen += 1
        assert np.mean(mask[either] == reference[either]) > 0.97, s["__key__"]
        for content in map(int, np.unique(mask[mask > 0])):
            o = objects[content]
            allowed = {o["inside"], content} if o["category"] != "liquid" else {o["inside"]}
            assert set(np.unique(s["mask_obj"][mask == content]).tolist()) <= allowed
            pieces_seen += o["category"] in CONTENT_KINDS
            assert o["visible_pixels"] == int((mask == content).sum())
        agree = (mask > 0) & (mask == reference)
        rel = np.abs(s["depth_content"][agree] - depth_content[agree]) / depth_content[agree]
        assert np.median(rel) < 1e-3, s["__key__"]
        assert np.all(s["depth_content"][mask == 0] == 0)
    assert seen >= 2 and pieces_seen >= 2, "pieces seen in the renders"
