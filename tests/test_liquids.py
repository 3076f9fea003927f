"""Liquid in transparent vessels: the volume checked on the stored meshes
with trimesh (containment, horizontal rays, the free surface), mask_content against a ray cast of
the stored meshes, and the real Cycles render with and without the liquid."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import render_tiny, tiny_recipe
from raycast import cast_contents

from generator.recipe import VESSEL_KINDS, RecipeError, recipe_from_dict
from generator.scene import sampling
from generator.scene.assets import DatasetStore
from generator.scene.objects import liquids
from generator.scene.objects.meshes import load_ply
from generator.scene.objects.vessels import make_vessel

TILTS = (0.0, 0.35, 0.9)  # radians about x: upright, leaning, steep


def _posed(angle: float) -> np.ndarray:
    pose = trimesh.transformations.rotation_matrix(angle, [1, 0, 0])
    pose[2, 3] = 0.1
    return pose


def _some_points(mesh: trimesh.Trimesh, n: int = 150) -> np.ndarray:
    """Up to n of the mesh's vertices (evenly strided: rims and floor included) and n surface samples."""
    vertices = mesh.vertices[:: max(1, len(mesh.vertices) // n)]
    return np.concatenate([vertices, trimesh.sample.sample_surface(mesh, n, seed=0)[0]])


def _inside_the_wall(vessel: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Points enclosed by the vessel's inner wall: not in the glass, and a horizontal ray (object
    frame) in each of four directions meets the vessel (a point beside or above it meets nothing)."""
    in_glass = vessel.contains(points)
    enclosed = np.ones(len(points), bool)
    for direction in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]):
        enclosed &= vessel.ray.intersects_any(points, np.tile(direction, (len(points), 1)))
    return enclosed & ~in_glass


@pytest.mark.parametrize("kind", ["cup", "bottle", "wine_glass", "jar"])
@pytest.mark.slow
def test_the_liquid_stays_inside_the_wall_with_a_level_surface(kind):
    vessel = make_vessel(kind, np.random.default_rng(3), height=0.12, wall_thickness=0.003)
    for angle in TILTS:
        pose = _posed(angle)
        filled = liquids.fill_cavity(vessel.cavity, pose, 0.5)
        assert filled is not None and filled.mesh.is_watertight, (kind, angle)
        points = _some_points(filled.mesh)
        inside = _inside_the_wall(vessel.mesh, points)
        assert inside.mean() == 1.0, f"{kind} at {angle}: {np.sum(~inside)} liquid points outside the inner wall"
        world = filled.mesh.copy().apply_transform(pose)
        top = world.face_normals[:, 2] > 0.999  # the free surface: faces looking straight up
        assert top.any()
        surface = world.vertices[np.unique(world.faces[top])]
        assert np.abs(surface[:, 2] - filled.level_z).max() < 1e-3, "the surface is the recorded level, horizontal"
        assert world.vertices[:, 2].max() == pytest.approx(filled.level_z, abs=1e-6)
        if angle == 0.0:  # upright: nothing spills, the volume is the drawn share
            assert filled.fill == pytest.approx(0.5, abs=1e-4)


def test_a_lying_open_vessel_spills_and_a_fill_of_zero_is_no_liquid():
    cup = make_vessel("cup", np.random.default_rng(1), height=0.1, wall_thickness=0.003)
    assert liquids.fill_cavity(cup.cavity, _posed(np.pi / 2), 0.6) is None  # all spilled
    steep = liquids.fill_cavity(cup.cavity, _posed(1.3), 0.6)
    assert steep is not None and steep.fill < 0.3  # what stays under the rim's lowest point
    assert liquids.fill_cavity(cup.cavity, _posed(0.0), 0.0) is None


@pytest.mark.slow
def test_bubbles_are_air_pockets_inside_the_liquid_clear_of_its_surface():
    jar = make_vessel("jar", np.random.default_rng(2), height=0.12, wall_thickness=0.003)
    plain = liquids.fill_cavity(jar.cavity, _posed(0.35), 0.7)
    bubbly, placed = liquids.add_bubbles(plain, 40, (0.0004, 0.0012), np.random.default_rng(3))
    assert placed == 40 and bubbly.mesh.is_watertight and bubbly.level_z == plain.level_z
    shells = sorted(bubbly.mesh.split(only_watertight=True), key=lambda m: -abs(m.volume))
    outer, bubbles = shells[0], shells[1:]
    assert len(bubbles) == placed  # one closed pocket per bubble, inside the liquid's outer surface
    assert outer.volume == pytest.approx(plain.volume, rel=1e-6)  # the outer surface untouched
    carved = sum(abs(b.volume) for b in bubbles)
    assert bubbly.volume == pytest.approx(plain.volume - carved, rel=1e-6)
    for b in bubbles:
        assert plain.mesh.contains(b.vertices).all()
        gap = -trimesh.proximity.signed_distance(plain.mesh, b.vertices).max()  # negative: inside
        assert gap < -0.9 * liquids.BUBBLE_GAP, "a bubble keeps its gap to the glass and the surface"
    clinging = [b for b in bubbles if trimesh.proximity.signed_distance(plain.mesh, b.vertices).min() < 1e-3]
    assert len(clinging) >= placed // 2  # most sit on the glass or under the surface


@pytest.mark.slow
def test_every_vessel_kind_has_a_closed_cavity_clear_of_the_glass():
    for kind in VESSEL_KINDS:
        vessel = make_vessel(kind, np.random.default_rng(5), height=0.15, wall_thickness=0.003)
        assert vessel.cavity.is_watertight and vessel.cavity.volume > 0, kind
        assert not vessel.mesh.contains(_some_points(vessel.cavity)).any(), kind


def _scene(recipe, tmp_path, index=0):
    store = DatasetStore(tmp_path)
    build = sampling.sample_scene(recipe, index, store)
    return sampling.describe(recipe, build, 0)


@pytest.mark.slow
def test_scenes_link_each_liquid_to_its_vessel_and_record_it(tmp_path):
    recipe = recipe_from_dict({"liquids": {"probability": 1.0}, "transparent": {"count": [3, 3]}})
    desc = _scene(recipe, tmp_path)
    vessels = {o.id: o for o in desc.objects if o.category in VESSEL_KINDS}
    contents = [o for o in desc.objects if o.category == "liquid"]
    assert contents and all(c.inside in vessels for c in contents)
    for c in contents:
        vessel = vessels[c.inside]
        assert c.object_to_world == vessel.object_to_world and c.mask_id == vessel.id
        assert c.transparent and c.materials[0].material_class == "liquid"
        assert c.source["type"] in recipe.liquids.types and 0 < c.source["fill"] <= 1
        vertices, faces, _ = load_ply(tmp_path / c.mesh)
        world = trimesh.transform_points(vertices, np.asarray(c.object_to_world))
        assert world[:, 2].max() == pytest.approx(c.source["level_z"], abs=1e-6)
        glass, gfaces, _ = load_ply(tmp_path / vessel.mesh)
        assert _inside_the_wall(trimesh.Trimesh(glass, gfaces), _some_points(trimesh.Trimesh(vertices, faces))).all()
    stored = json.loads(desc.model_dump_json())
    assert [o["inside"] for o in stored["objects"] if o["category"] == "liquid"] == [c.inside for c in contents]
    assert "inside" not in next(o for o in stored["objects"] if o["category"] != "liquid")


@pytest.mark.slow
def test_a_fill_of_zero_gives_no_content_and_liquids_are_seeded(tmp_path):
    none = recipe_from_dict({"liquids": {"probability": 1.0, "fill": [0.0, 0.0]}})
    assert not [o for o in _scene(none, tmp_path).objects if o.category == "liquid"]
    full = recipe_from_dict({"liquids": {"probability": 1.0}})
    assert _scene(full, tmp_path / "a").model_dump_json() == _scene(full, tmp_path / "b").model_dump_json()


@pytest.mark.slow
def test_user_meshes_with_a_cavity_hold_liquid_and_others_are_recorded(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    cup = make_vessel("cup", np.random.default_rng(8), height=0.1, wall_thickness=0.003, decorations={})
    cup.mesh.export(folder / "cup.obj")
    trimesh.creation.box(extents=[0.05, 0.04, 0.08]).export(folder / "brick.obj")
    recipe = recipe_from_dict(
        {
            "transparent": {"count": [2, 2], "mesh_folders": [str(folder)], "user_mesh_probability": 1.0},
            "liquids": {"probability": 1.0, "fill": [0.3, 0.6], "user_meshes": True},
        }
    )
    filled, refused = 0, 0
    for index in range(6):
        desc = _scene(recipe, tmp_path / str(index), index)
        users = {o.id: o for o in desc.objects if o.category == "user"}
        for liquid in (o for o in desc.objects if o.category == "liquid"):
            vessel = users[liquid.inside]
            assert vessel.source["path"].endswith("cup.obj")
            glass, gfaces, _ = load_ply(tmp_path / str(index) / vessel.mesh)
            vertices, faces, _ = load_ply(tmp_path / str(index) / liquid.mesh)
            assert _inside_the_wall(
                trimesh.Trimesh(glass, gfaces), _some_points(trimesh.Trimesh(vertices, faces))
            ).all()
            world = trimesh.transform_points(vertices, np.asarray(liquid.object_to_world))
            assert world[:, 2].max() == pytest.approx(liquid.source["level_z"], abs=1e-6)
            filled += 1
        refused += sum("brick.obj: holds no liquid: no inner cavity" in why for why in desc.dropped)
        bricks = [o for o in users.values() if o.source["path"].endswith("brick.obj")]
        assert not [o for o in desc.objects if o.category == "liquid" and o.inside in {b.id for b in bricks}]
    assert filled >= 2 and refused >= 2
    off = recipe_from_dict({**json.loads(recipe.model_dump_json()), "liquids": {"probability": 1.0}})
    assert not [o for o in _scene(off, tmp_path / "off").objects if o.category == "liquid"]  # opt-in


@pytest.mark.parametrize(
    "liquids_settings, field",
    [
        ({"fill": [0.2, 1.5]}, "liquids.fill"),
        ({"fill": [-0.1, 0.5]}, "liquids.fill"),
        ({"probability": 2}, "liquids.probability"),
        ({"types": {}}, "liquids.types"),
        ({"types": {"water": {"weight": 0}}}, "liquids.types"),
        ({"types": {"tea": {"ior": [0.5, 1.2]}}}, "liquids.types.tea.ior"),
    ],
)
def test_bad_liquid_settings_name_the_field(liquids_settings, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"liquids": liquids_settings})
    assert field in [p[0] for p in err.value.problems], err.value


# -- the real Cycles ---------------------------------------------------------------------------


@pytest.mark.render
def test_content_labels_match_the_ray_cast_and_lie_in_their_vessel(rendered_liquids):
    _, root, samples = rendered_liquids
    seen = 0
    for s in samples:
        meta, mask = s["meta"], s["mask_content"]
        links = {o["id"]: o["inside"] for o in meta["objects"] if o.get("inside")}
        for content, vessel in links.items():
            assert np.all(s["mask_obj"][mask == content] == vessel)  # mask_content within its vessel's mask_obj
        reference, depth_content, depth_empty = cast_contents(root, meta)
        both = (s["depth_empty"] > 0) & (depth_empty > 0)
        rel = np.abs(s["depth_empty"][both] - depth_empty[both]) / depth_empty[both]
        assert np.median(rel) < 1e-3 and np.mean(rel < 0.01) > 0.97, s["__key__"]  # the vessels empty
        assert np.all(s["depth_content"][mask == 0] == 0)
        either = (mask > 0) | (reference > 0)
        if either.sum() < 20:
            continue
        seen += 1
        assert np.mean(mask[either] == reference[either]) > 0.97, s["__key__"]
        agree = (mask > 0) & (mask == reference)
        rel = np.abs(s["depth_content"][agree] - depth_content[agree]) / depth_content[agree]
        assert np.median(rel) < 1e-3, s["__key__"]  # the liquid's first surface behind the glass
        for o in meta["objects"]:
            if o.get("inside"):
                assert o["visible_pixels"] == int((mask == o["id"]).sum())
    assert seen >= 2, "liquids seen in at least two samples"


@pytest.mark.render
def test_the_liquid_changes_the_glass_and_the_twin_stays_consistent(rendered_liquids, tmp_path):
    recipe, _, filled = rendered_liquids
    empty_recipe = tiny_recipe(
        **{**json.loads(recipe.model_dump_json()), "liquids": {"probability": 1.0, "fill": [0, 0]}}
    )
    _, _, empty = render_tiny(empty_recipe, tmp_path)
    assert [s["__key__"] for s in empty] == [s["__key__"] for s in filled]
    changed = 0
    for a, b in zip(filled, empty, strict=True):
        assert not b["mask_content"].any()  # fill 0: no content
        inside = a["mask_content"] > 0
        for vessel in {
            o["inside"] for o in a["meta"]["objects"] if o.get("inside")
        }:  # the vessels' extent is unchanged
            np.testing.assert_array_equal(a["mask_obj"] == vessel, b["mask_obj"] == vessel)
        if inside.sum() < 30:
            continue
        diff = np.abs(a["transparent"].astype(float) - b["transparent"].astype(float)).mean(2)
        changed += diff[inside].mean() > 3 * max(diff[a["mask_obj"] == 0].mean(), 0.5)
        # the opaque twin: the metal vessel hides what is inside but where the surface shows from above
        twin = np.abs(a["opaque"].astype(float) - b["opaque"].astype(float)).mean(2)
        assert twin[a["mask_obj"] == 0].mean() < 4.0
    assert changed >= 2, "the liquid visibly changes the transparent image inside the vessels"
