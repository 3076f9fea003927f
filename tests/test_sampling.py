"""Scene sampling: determinism, views, plan, keys, physical placement, materials, environments."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from raycast import world_to_pixels

from generator.recipe import recipe_from_dict
from generator.rng import rng_for
from generator.scene import sampling
from generator.scene.assets import DatasetStore, NamingStore
from generator.scene.description import sample_key
from generator.scene.objects.meshes import load_ply
from generator.scene.objects.vessels import VESSEL_KINDS
from generator.scene.set import environments

BUSY = {"transparent": {"count": [3, 6]}, "distractors": {"count": [3, 6]}}


def recipe(**data):
    base = {"render": {"width": 64, "height": 48}}
    base.update(data)
    return recipe_from_dict(base)


def desc_json(r, scene, view=0, store=None):
    build = sampling.sample_scene(r, scene, store or NamingStore())
    return sampling.describe(r, build, view).model_dump_json()


# ------------------------------------------------------------------------------------- determinism


def test_same_seed_and_index_give_identical_description():
    r = recipe(seed=3, **BUSY)
    assert desc_json(r, 2) == desc_json(r, 2)


def test_independent_of_call_order_and_history():
    r = recipe(seed=11, **BUSY)
    first = {i: desc_json(r, i) for i in (4, 0, 2)}
    # unrelated sampling in between, with another recipe and a shared store
    store = NamingStore()
    for i in range(6):
        sampling.sample_scene(recipe(seed=99), i, store)
    np.random.seed(12345)
    np.random.uniform(size=10)
    again = {i: desc_json(r, i, store=store) for i in (2, 0, 4)}
    assert again == first


def test_equal_recipes_loaded_separately_agree():
    a, b = recipe(seed=8, **BUSY), recipe(seed=8, **BUSY)
    assert desc_json(a, 1) == desc_json(b, 1)


def _content(r, scene, view=0):
    d = sampling.describe(r, sampling.sample_scene(r, scene, NamingStore()), view)
    return ([o.model_dump_json() for o in d.objects], d.camera.model_dump_json(), d.environment.model_dump_json())


def test_different_index_gives_different_scene():
    r = recipe(seed=5, **BUSY)
    objs = [_content(r, i)[0] for i in range(4)]
    cams = [_content(r, i)[1] for i in range(4)]
    assert len({tuple(o) for o in objs}) == 4
    assert len(set(cams)) == 4


def test_different_seed_gives_different_scene():
    a, b = _content(recipe(seed=1, **BUSY), 0), _content(recipe(seed=2, **BUSY), 0)
    assert a[0] != b[0]
    assert a[1] != b[1]
    assert a[2] != b[2]


def test_camera_stream_independent_of_scene_stream():
    # changing only camera settings must not change the sampled objects
    a = _content(recipe(seed=4, **BUSY), 3)
    b = _content(recipe(seed=4, camera={"distance": [2.0, 3.0]}, **BUSY), 3)
    assert a[0] == b[0]
    assert a[1] != b[1]


# ------------------------------------------------------------------------------------- views / plan


def test_views_share_scene_but_differ_in_camera():
    r = recipe(seed=6, views_per_scene=3, **BUSY)
    build = sampling.sample_scene(r, 2, NamingStore())
    views = [sampling.describe(r, build, v) for v in range(3)]
    for d in views[1:]:
        assert [o.model_dump() for o in d.objects] == [o.model_dump() for o in views[0].objects]
        assert d.environment == views[0].environment
    cams = [np.array(d.camera.cam_to_world) for d in views]
    assert not np.allclose(cams[0], cams[1]) and not np.allclose(cams[1], cams[2])
    assert [d.index for d in views] == [6, 7, 8]
    assert [d.view_index for d in views] == [0, 1, 2]
    assert len({d.render.seed for d in views}) == 3
    assert len({d.key for d in views}) == 3


def test_view_description_does_not_depend_on_rebuilding():
    r = recipe(seed=6, views_per_scene=2, **BUSY)
    a = sampling.describe(r, sampling.sample_scene(r, 1, NamingStore()), 1).model_dump_json()
    build = sampling.sample_scene(r, 1, NamingStore())
    sampling.describe(r, build, 0)
    assert sampling.describe(r, build, 1).model_dump_json() == a


@pytest.mark.parametrize("samples, views", [(1, 1), (7, 1), (7, 3), (12, 4), (5, 10)])
def test_plan_enumerates_scene_view_pairs(samples, views):
    r = recipe(samples=samples, views_per_scene=views)
    pairs = sampling.plan(r)
    assert len(pairs) == samples
    assert len(set(pairs)) == samples
    assert pairs == sorted(pairs)
    for i, (s, v) in enumerate(pairs):
        assert s * views + v == i
        assert 0 <= v < views
    assert sampling.plan(r, 3) == [(i // views, i % views) for i in range(3)]


def test_plan_index_matches_description_index():
    r = recipe(samples=6, views_per_scene=3)
    for i, (s, v) in enumerate(sampling.plan(r)):
        d = sampling.describe(r, sampling.sample_scene(r, s, NamingStore()), v)
        assert d.index == i and d.scene_index == s and d.view_index == v


def test_keys_are_safe_file_names():
    r = recipe(samples=30, views_per_scene=7)
    keys = [sample_key(s, v) for s, v in sampling.plan(r)] + [sample_key(9_999_999, 999)]
    assert len(set(keys)) == len(keys)
    for k in keys:
        assert re.fullmatch(r"[A-Za-z0-9_-]+", k), k
        assert "." not in k
    assert sampling.describe(r, sampling.sample_scene(r, 4, NamingStore()), 2).key == sample_key(4, 2)


def test_keys_sort_in_plan_order():
    r = recipe(samples=40, views_per_scene=3)
    keys = [sample_key(s, v) for s, v in sampling.plan(r)]
    assert keys == sorted(keys)


# -------------------------------------------------------------------------------------- placement

PLACEMENT_SCENES = 30


@pytest.fixture(scope="module")
def placed(tmp_path_factory):
    """30 busy scenes with their meshes written as PLY; returns (root, recipe, builds)."""
    root = tmp_path_factory.mktemp("placement")
    r = recipe(seed=21, environment={"blender_weight": 0, "procedural_weight": 1}, **BUSY)
    store = DatasetStore(root)
    builds = [sampling.sample_scene(r, i, store) for i in range(PLACEMENT_SCENES)]
    return root, r, builds


def world_vertices(root, obj):
    v, _, _ = load_ply(root / obj.mesh)
    m = np.array(obj.object_to_world)
    return v.astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def test_placement_many_objects(placed):
    _, _, builds = placed
    counts = [len(b.objects) - 1 for b in builds]
    assert min(counts) >= 6 and max(counts) <= 12
    assert sum(len(b.dropped) for b in builds) <= len(builds)  # occasional, not systematic


def test_mesh_files_written(placed):
    root, _, builds = placed
    for b in builds:
        for o in b.objects:
            assert o.mesh.startswith("meshes/") and o.mesh.endswith(".ply")
            assert (root / o.mesh).is_file()


def test_table_top_at_z0(placed):
    root, _, builds = placed
    for b in builds:
        table = [o for o in b.objects if o.category == "table"]
        assert len(table) == 1 and b.objects[-1] is table[0]
        w = world_vertices(root, table[0])
        assert abs(w[:, 2].max()) < 1e-6
        assert w[:, 2].min() < -0.001  # it has thickness below the top


def test_objects_rest_on_table(placed):
    root, _, builds = placed
    for b in builds:
        for o in b.objects[:-1]:
            z = world_vertices(root, o)[:, 2]
            assert 0.0 <= z.min() <= 1e-3, (b.scene_index, o.name, z.min())


def _hull(points_xy):
    return cv2.convexHull(np.ascontiguousarray(points_xy, np.float32))


def test_no_two_objects_interpenetrate(placed):
    root, _, builds = placed
    for b in builds:
        hulls = [(o.name, _hull(world_vertices(root, o)[:, :2])) for o in b.objects[:-1]]
        for i in range(len(hulls)):
            for j in range(i + 1, len(hulls)):
                area, _ = cv2.intersectConvexConvex(hulls[i][1], hulls[j][1])
                assert area == pytest.approx(0.0, abs=1e-12), (b.scene_index, hulls[i][0], hulls[j][0], area)


def test_hull_check_detects_overlap():
    # the independent check itself must see an overlap when there is one
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    area, _ = cv2.intersectConvexConvex(_hull(sq), _hull(sq + 0.5))
    assert area == pytest.approx(0.25, rel=1e-4)


def test_everything_within_table(placed):
    root, _, builds = placed
    for b in builds:
        half = np.abs(world_vertices(root, b.objects[-1])[:, :2]).max(0)
        for o in b.objects[:-1]:
            xy = world_vertices(root, o)[:, :2]
            assert np.all(np.abs(xy) <= half + 1e-9), (b.scene_index, o.name, np.abs(xy).max(), half)


def test_bounds_enclose_objects(placed):
    root, _, builds = placed
    for b in builds:
        allv = np.concatenate([world_vertices(root, o) for o in b.objects[:-1]])
        assert np.all(allv.min(0) >= b.bounds[0] - 1e-5)
        assert np.all(allv.max(0) <= b.bounds[1] + 1e-5)


def test_object_ids_are_1_to_n(placed):
    _, _, builds = placed
    for b in builds:
        ids = [o.id for o in b.objects]
        assert ids == list(range(1, len(ids) + 1))
        assert len({o.name for o in b.objects}) == len(ids)


def test_transparent_flags_match_materials(placed):
    _, r, builds = placed
    seen_transparent = seen_opaque = 0
    for b in builds:
        for o in b.objects:
            assert o.transparent == any(m.transparent for m in o.materials)
            assert len(o.materials) == len(o.parts)
            if o.category in VESSEL_KINDS:
                assert o.transparent and o.materials[0].transparent
                assert all(not m.transparent for m in o.materials[1:])
                seen_transparent += 1
            else:
                assert not o.transparent
                seen_opaque += 1
    assert seen_transparent > 0 and seen_opaque > 0


def test_ior_within_class_range(placed):
    _, r, builds = placed
    classes = r.transparent.classes
    n = 0
    for b in builds:
        for o in b.objects:
            for m in o.materials:
                if m.transparent:
                    c = classes[m.material_class]
                    assert c.ior[0] <= m.ior <= c.ior[1]
                    assert c.transmission[0] <= m.transmission <= c.transmission[1]
                    assert c.roughness[0] <= m.roughness <= c.roughness[1]
                    n += 1
    assert n > 0


def test_custom_material_classes():
    r = recipe(
        seed=2,
        transparent={
            "count": [4, 4],
            "classes": {"water": {"ior": 1.33, "weight": 1}, "crystal": {"ior": [2.0, 2.2], "weight": 1}},
        },
    )
    seen = set()
    for i in range(10):
        for o in sampling.sample_scene(r, i, NamingStore()).objects:
            for m in o.materials:
                if m.transparent:
                    seen.add(m.material_class)
                    if m.material_class == "water":
                        assert m.ior == pytest.approx(1.33)
                    else:
                        assert m.material_class == "crystal" and 2.0 <= m.ior <= 2.2
    assert seen == {"water", "crystal"}


def test_counts_follow_recipe():
    r = recipe(seed=0, transparent={"count": 2}, distractors={"count": 0})
    for i in range(5):
        b = sampling.sample_scene(r, i, NamingStore())
        assert len(b.objects) + len(b.dropped) == 3
        assert sum(o.category in VESSEL_KINDS for o in b.objects) == 2 - len(b.dropped)


def test_kinds_restrict_categories():
    r = recipe(seed=0, transparent={"count": [3, 3], "kinds": ["cup", "bowl"]}, distractors={"count": 0})
    cats = {o.category for i in range(5) for o in sampling.sample_scene(r, i, NamingStore()).objects}
    assert cats <= {"cup", "bowl", "table"} and cats != {"table"}


# --------------------------------------------------------------------------------------- camera


def test_fixed_camera_distance_and_centred_target():
    r = recipe(seed=3, camera={"distance": 0.8, "look_at_jitter": 0, "elevation_deg": [30, 50]}, **BUSY)
    for i in range(5):
        build = sampling.sample_scene(r, i, NamingStore())
        cam = sampling.describe(r, build, 0).camera
        c2w = np.array(cam.cam_to_world)
        target = build.bounds.mean(0)
        assert np.linalg.norm(c2w[:3, 3] - target) == pytest.approx(0.8)
        uv, z = world_to_pixels(np.array(cam.K), c2w, target[None])
        assert uv[0] == pytest.approx([cam.K[0][2], cam.K[1][2]], abs=1e-6)
        assert z[0] == pytest.approx(0.8)
        elevation = np.degrees(np.arcsin((c2w[2, 3] - target[2]) / 0.8))
        assert 30 - 1e-6 <= elevation <= 50 + 1e-6
        assert (cam.width, cam.height) == (64, 48)


# ----------------------------------------------------------------------------------- environment


def test_procedural_environment_only():
    r = recipe(seed=1, environment={"blender_weight": 0, "procedural_weight": 1})
    for i in range(5):
        env = sampling.sample_scene(r, i, NamingStore()).environment
        assert env.source == "procedural"
        assert env.params
        assert env.path == "environments/" + environments.procedural_name(env.params)
        assert 0.7 <= env.strength <= 1.5 and 0 <= env.rotation_deg <= 360


def test_blender_environment_only():
    hdris = environments.blender_hdris()
    if not hdris:
        pytest.skip("the bpy package's studio-light HDRIs are not installed")
    r = recipe(seed=1, environment={"blender_weight": 1, "procedural_weight": 0})
    names = set()
    for i in range(10):
        env = sampling.sample_scene(r, i, NamingStore()).environment
        assert env.source == "blender"
        assert env.path in {environments.catalog_reference(p) for p in hdris}  # portable: a catalog name, not a path
        names.add(env.name)
    assert len(names) > 1


def test_dataset_store_writes_procedural_environment(tmp_path):
    r = recipe(seed=1, environment={"blender_weight": 0, "procedural_weight": 1})
    env = sampling.sample_scene(r, 0, DatasetStore(tmp_path)).environment
    assert (tmp_path / env.path).is_file()


def _params(i):
    return environments.sample_procedural_params(rng_for(42, i))


@pytest.mark.parametrize("i", range(5))
def test_procedural_hdr_properties(i):
    p = _params(i)
    img = environments.procedural_hdr(p, width=64)
    assert img.shape == (32, 64, 3)
    assert img.dtype == np.float32
    assert np.all(np.isfinite(img))
    assert np.all(img >= 0)
    assert img.max() > 0
    assert np.array_equal(img, environments.procedural_hdr(p, width=64))
    assert environments.procedural_name(p) == environments.procedural_name(_params(i))


def test_procedural_hdr_default_width_and_variation():
    a, b = environments.procedural_hdr(_params(0)), environments.procedural_hdr(_params(1))
    assert a.shape == (256, 512, 3)
    assert not np.array_equal(a, b)
    assert environments.procedural_name(_params(0)) != environments.procedural_name(_params(1))
