"""Real Cycles renders of a tiny recipe, checked against an independent trimesh ray cast."""

from __future__ import annotations

import numpy as np
import pytest
from raycast import cast as ray_cast
from raycast import world_to_pixels

pytestmark = pytest.mark.render


@pytest.fixture(
    scope="module", params=["rendered", "rendered_clutter", "rendered_room", "rendered_liquids", "rendered_contents"]
)
def with_reference(request):
    """Each sample with the ray cast of its stored meshes: rest placement, a physics pile in a
    container, a drop on a table in a room (walls, floor, shelf: far, large surfaces), and vessels
    holding liquid (a liquid is its vessel in mask_obj)."""
    recipe, root, samples = request.getfixturevalue(request.param)
    return [(s, ray_cast(root, s["meta"])) for s in samples]


def test_dataset_complete(rendered):
    recipe, root, samples = rendered
    assert [s["__key__"] for s in samples] == ["s0000000_v000", "s0000000_v001", "s0000001_v000"]
    for s in samples:
        assert s["transparent"].shape == (72, 96, 3) and s["transparent"].dtype == np.uint8
        assert s["mask_obj"].dtype == np.uint16 and s["mask_tr"].dtype == np.uint8
        assert s["depth"].dtype == np.float32 and s["normal"].dtype == np.float32
        for obj in s["meta"]["objects"]:
            assert (root / obj["mesh"]).is_file()


def test_views_share_the_scene(rendered):
    _, _, (a, b, c) = rendered
    assert a["meta"]["scene"]["objects"] == b["meta"]["scene"]["objects"]
    assert a["meta"]["environment"] == b["meta"]["environment"]
    assert a["meta"]["cam_to_world"] != b["meta"]["cam_to_world"]
    assert a["meta"]["scene"]["objects"] != c["meta"]["scene"]["objects"]


def test_masks_consistent(rendered):
    for s in rendered[2]:
        mask_obj, mask_tr = s["mask_obj"], s["mask_tr"]
        assert set(np.unique(mask_tr)) <= {0, 1}
        assert np.all(mask_obj[mask_tr == 1] > 0), "mask_tr must lie inside mask_obj"
        ids = {o["id"]: o for o in s["meta"]["objects"]}
        assert set(np.unique(mask_obj)) - {0} <= set(ids)
        for oid, obj in ids.items():
            assert obj["fully_occluded"] == (not np.any(mask_obj == oid))
            assert obj["visible_pixels"] == int(np.sum(mask_obj == oid))
        # transparent pixels belong to transparent objects only
        tr_ids = set(np.unique(mask_obj[mask_tr == 1]))
        assert all(ids[i]["transparent"] for i in tr_ids)


def test_mixed_materials_make_holes_in_mask_tr(rendered):
    """Caps / labels / blocks are opaque parts inside M_obj: M_tr is a strict subset there."""
    holes = 0
    for s in rendered[2]:
        for obj in s["meta"]["objects"]:
            if obj["transparent"] and len(obj["parts"]) > 1:
                inside = s["mask_obj"] == obj["id"]
                holes += int(np.sum(inside & (s["mask_tr"] == 0)))
    assert holes > 0


def test_depth_positive_exactly_on_surfaces(rendered):
    for s in rendered[2]:
        assert np.all(np.isfinite(s["depth"]))
        np.testing.assert_array_equal(s["depth"] > 0, s["mask_obj"] > 0)


def test_pair_differs_inside_objects_only_where_transparent(rendered):
    """The opaque twin swaps the transparent materials only (same scene, camera and noise seed): on glass
    the images differ strongly (here 70-90 levels on average); off the glass only indirect light changes
    (shadows and reflections of the swapped objects: about 0.5-1.7 levels on average here)."""
    for s in rendered[2]:
        diff = np.abs(s["transparent"].astype(int) - s["opaque"].astype(int))
        inside = s["mask_tr"] == 1
        assert diff[inside].mean() > 5.0, "the metallic twin must look different on glass"
        assert diff[~inside].mean() < 3.0, "off the glass the twin must be the same image (only glass is swapped)"


def test_depth_matches_ray_cast(with_reference):
    for s, (depth, ids, _, _) in with_reference:
        same = (ids > 0) & (ids == s["mask_obj"])
        assert same.sum() > 0.97 * (ids > 0).sum(), "instance ids disagree with the ray cast"
        rel = np.abs(s["depth"][same] - depth[same]) / depth[same]
        assert np.median(rel) < 1e-3, f"median relative depth error {np.median(rel):.2e}"
        assert np.percentile(rel, 90) < 1e-2


def test_depth_is_the_glass_surface(with_reference):
    """On transparent pixels depth is the first (glass) surface, not what lies behind it."""
    checked = 0
    for s, (depth, ids, transparent, _) in with_reference:
        glass = (s["mask_tr"] == 1) & transparent & (ids == s["mask_obj"])
        checked += glass.sum()
        rel = np.abs(s["depth"][glass] - depth[glass]) / depth[glass]
        assert np.median(rel) < 1e-3
    assert checked > 50


def test_transparent_mask_matches_ray_cast(with_reference):
    for s, (_, ids, transparent, _) in with_reference:
        same = (ids > 0) & (ids == s["mask_obj"])
        agree = np.mean((s["mask_tr"][same] == 1) == transparent[same])
        assert agree > 0.95


def test_normals_unit_and_match_faces(with_reference):
    for s, (_, ids, _, normal) in with_reference:
        n = s["normal"]
        length = np.linalg.norm(n, axis=-1)
        surface = s["depth"] > 0
        np.testing.assert_allclose(length[surface], 1.0, atol=1e-4)
        assert np.all(length[~surface] == 0)
        same = (ids > 0) & (ids == s["mask_obj"])
        cos = np.clip(np.sum(n[same] * normal[same], axis=-1), -1, 1)
        angle = np.degrees(np.arccos(cos))
        assert np.median(angle) < 3.0, f"median normal error {np.median(angle):.2f} deg"
        assert np.percentile(angle, 90) < 15.0


def test_renderer_reuses_environments_across_scenes(rendered):
    """One long-lived renderer going back to an HDR it used before (a cached image) renders it again."""
    from generator.render.cycles.session import CyclesRenderer
    from generator.scene.description import SceneDescription

    _, root, samples = rendered
    first, other = (SceneDescription.model_validate(s["meta"]["scene"]) for s in (samples[0], samples[2]))
    renderer = CyclesRenderer(root)
    try:
        a = renderer.render(first)
        renderer.render(other)
        again = renderer.render(first)
    finally:
        renderer.close()
    np.testing.assert_array_equal(a.depth, again.depth)
    np.testing.assert_array_equal(a.object_index, again.object_index)
    assert np.abs(a.transparent - again.transparent).mean() < 1e-6  # same seed, same scene: same image


def test_intrinsics_match_blender_projection():
    """K from camera.intrinsics reproduces Blender's own projection (world_to_camera_view)."""
    import bpy
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Matrix, Vector

    from generator.scene.view.camera import intrinsics, look_at, to_blender_camera

    scene = bpy.context.scene
    cam = bpy.data.objects.new("k_test", bpy.data.cameras.new("k_test"))
    scene.collection.objects.link(cam)
    rng = np.random.default_rng(0)
    try:
        for w, h, fit, shift in [
            (96, 72, "AUTO", (0, 0)),
            (60, 100, "AUTO", (0.1, -0.05)),
            (80, 80, "HORIZONTAL", (0.0, 0.2)),
            (120, 64, "VERTICAL", (-0.1, 0)),
        ]:
            scene.render.resolution_x, scene.render.resolution_y = w, h
            scene.render.resolution_percentage = 100
            data = cam.data
            data.lens, data.sensor_width, data.sensor_height, data.sensor_fit = 30.0, 36.0, 24.0, fit
            data.shift_x, data.shift_y = shift
            c2w = look_at([0.3, -0.8, 0.6], [0, 0, 0.05])
            cam.matrix_world = Matrix(to_blender_camera(c2w).tolist())
            bpy.context.view_layer.update()
            K = intrinsics(w, h, 30.0, 36.0, 24.0, fit, *shift)
            points = rng.uniform(-0.1, 0.1, (20, 3)) + [0, 0, 0.05]
            uv, z = world_to_pixels(K, c2w, points)
            for p, (u, v), zz in zip(points, uv, z, strict=True):
                ndc = world_to_camera_view(scene, cam, Vector(p))
                assert ndc.z == pytest.approx(zz, rel=1e-5)
                # Blender's normalized frame: (0,0) bottom-left corner; OpenCV: pixel centres at integers
                assert u == pytest.approx(ndc.x * w - 0.5, abs=1e-3)
                assert v == pytest.approx((1 - ndc.y) * h - 0.5, abs=1e-3)
    finally:
        bpy.data.objects.remove(cam)
