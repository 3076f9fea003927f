"""Active-stereo IR pair rendered in real Cycles (generator.render.cycles.stereo_ir), at 96x72."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_recipe

pytestmark = pytest.mark.render

# the projector pattern is sized for the tiny camera: ~1 projector pixel per camera pixel
SETTINGS = dict(model="stereo", stereo=dict(pattern_size=128, samples=16))


def _scene_state(renderer):
    import bpy

    scene = renderer.scene
    return {
        "objects": sorted(o.name for o in scene.objects),
        "lights": sorted((o.name, o.data.energy) for o in scene.objects if o.type == "LIGHT"),
        "camera": (scene.camera.name, np.round(np.array(scene.camera.matrix_world), 5).tolist()),
        "camera_data": tuple(
            getattr(scene.camera.data, k) for k in ("lens", "sensor_width", "sensor_fit", "shift_x", "shift_y")
        ),
        "resolution": (scene.render.resolution_x, scene.render.resolution_y),
        "world_block": (scene.world.name, len(bpy.data.worlds)),
        "cycles": (scene.cycles.samples, scene.cycles.seed, scene.cycles.use_denoising),
        "world": [n.inputs["Strength"].default_value for n in scene.world.node_tree.nodes if n.type == "BACKGROUND"],
        "blocks": (len(bpy.data.objects), len(bpy.data.lights), len(bpy.data.images), len(bpy.data.cameras)),
    }


@pytest.fixture(scope="module")
def stereo(tmp_path_factory):
    from generator.labels import sensor_depth as sd
    from generator.labels.masks import make_labels
    from generator.recipe import SensorDepth
    from generator.render.cycles.session import CyclesRenderer
    from generator.render.cycles.stereo_ir import render_ir_pair
    from generator.scene.assets import DatasetStore
    from generator.scene.sampling import describe, sample_scene

    root = tmp_path_factory.mktemp("stereo")
    recipe = tiny_recipe()
    desc = describe(recipe, sample_scene(recipe, 0, DatasetStore(root)), 0)
    renderer = CyclesRenderer(root)
    try:
        before = renderer.render(desc)
        state = _scene_state(renderer)
        settings = SensorDepth(**SETTINGS)
        timings = {}
        left, right = render_ir_pair(renderer, desc, settings, timings=timings)
        state_after = _scene_state(renderer)
        after = renderer.render(desc)
    except BaseException:
        renderer.close()
        raise
    labels = make_labels(before, np.array(desc.camera.cam_to_world))
    table_id = next(o.id for o in desc.objects if o.category == "table")
    raw = sd.stereo_raw_depth(left, right, np.array(desc.camera.K), settings, width=desc.camera.width)
    print(f"\nIR pair 96x72, {settings.stereo.samples} spp: {timings}")
    w = desc.camera.width
    margin = sd.ir_margin(desc.camera.K[0][0], 0.050, settings.sensor.min_depth_m, settings.sensor.max_depth_m)
    assert left.shape == right.shape == (desc.camera.height, w + margin)
    yield dict(
        renderer=renderer,
        desc=desc,
        settings=settings,
        left=left[:, margin:],  # the RGB camera's pixels
        right=right[:, margin:],
        labels=labels,
        table=labels["mask_obj"] == table_id,
        state=(state, state_after),
        renders=(before, after),
        raw_m=raw.astype(np.float64) / 1000.0,
    )
    renderer.close()


def _erode(mask, r=2):
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0


def test_ir_pair_shape_and_dots(stereo):
    left, right, table = stereo["left"], stereo["right"], _erode(stereo["table"])
    for img in (left, right):
        assert img.shape == (72, 96) and img.dtype == np.float32 and np.all(np.isfinite(img)) and img.min() >= 0
    assert table.sum() > 500
    # dots: high local contrast (std / mean in 5x5 windows) on the table
    import cv2

    mean = cv2.blur(left.astype(np.float64), (5, 5))
    std = np.sqrt(np.maximum(cv2.blur(left.astype(np.float64) ** 2, (5, 5)) - mean**2, 0))
    contrast = np.median((std / np.maximum(mean, 1e-9))[table & (mean > 0)])
    print(f"median local contrast on the table: {contrast:.2f}")
    assert contrast > 0.4


def test_right_is_left_shifted_by_disparity(stereo):
    """On the table, right(u - fx·B/z, v) = left(u, v) (a rectified pair, GT depth from the RGB render)."""
    import cv2

    left, right, desc = stereo["left"], stereo["right"], stereo["desc"]
    depth = stereo["labels"]["depth"]
    fx, baseline = desc.camera.K[0][0], 0.050
    h, w = left.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    disparity = np.where(depth > 0, fx * baseline / np.maximum(depth, 1e-6), 0).astype(np.float32)
    table = _erode(stereo["table"], 3) & (u - disparity >= 2)
    assert table.sum() > 300

    def corr(shift):
        warped = cv2.remap(right, u - disparity - shift, v, cv2.INTER_LINEAR)
        return np.corrcoef(left[table], warped[table])[0, 1]

    scores = {s: corr(s) for s in (-3, -2, 0, 2, 3)}
    print("correlation of left and disparity-warped right vs extra shift:", {k: round(x, 2) for k, x in scores.items()})
    assert scores[0] > 0.6
    assert scores[0] > max(scores[s] for s in (-3, -2, 2, 3)) + 0.3
    # per pixel: the best integer shift of a 7x7 window is the GT disparity (within 1 px) at most table pixels
    rng = np.random.default_rng(0)
    ys, xs = np.nonzero(_erode(stereo["table"], 4) & (u - disparity >= 20) & (u < w - 4))
    pick = rng.choice(len(ys), size=min(40, len(ys)), replace=False)
    hits = 0
    for y, x in zip(ys[pick], xs[pick], strict=True):
        patch = left[y - 3 : y + 4, x - 3 : x + 4].ravel()
        best = max(
            range(0, 17),
            key=lambda d: (
                np.corrcoef(patch, right[y - 3 : y + 4, x - d - 3 : x - d + 4].ravel())[0, 1] if x - d - 3 >= 0 else -2
            ),
        )
        hits += abs(best - disparity[y, x]) <= 1.0
    print(f"best-shift == GT disparity (±1 px) at {hits}/{len(pick)} table pixels")
    assert hits >= 0.7 * len(pick)


def _score(raw, gt, mask):
    valid = mask & (raw > 0)
    rel = np.abs(raw - gt) / np.maximum(gt, 1e-6)
    return {
        "pixels": int(mask.sum()),
        "valid": float(valid.sum() / max(mask.sum(), 1)),
        "good": float((valid & (rel < 0.05)).sum() / max(mask.sum(), 1)),
        "good_of_valid": float((valid & (rel < 0.05)).sum() / max(valid.sum(), 1)),
        "median_rel": float(np.median(rel[valid])) if valid.any() else float("nan"),
    }


def test_sgbm_recovers_table_and_fails_on_glass(stereo):
    raw, gt = stereo["raw_m"], stereo["labels"]["depth"].astype(np.float64)
    assert raw.shape == gt.shape  # the pair is rendered wider on the left; the depth is the RGB frame
    table = _erode(stereo["table"])  # the whole width: no invalid band on the left (ir_margin)
    glass = stereo["labels"]["mask_tr"] > 0
    t, g = _score(raw, gt, table), _score(raw, gt, glass)
    print(f"table: {t}\nglass: {g}")
    assert t["valid"] >= 0.85 and t["median_rel"] < 0.03 and t["good_of_valid"] > 0.8
    assert (raw[:, :8][_erode(stereo["table"])[:, :8]] > 0).mean() > 0.7  # the leftmost columns too
    assert g["pixels"] > 200
    assert g["good"] < 0.5 * t["good"]  # glass: mostly no return or the wrong (behind / reflected) depth
    assert g["good_of_valid"] < t["good_of_valid"] - 0.2


def test_scene_restored(stereo):
    state, state_after = stereo["state"]
    assert state_after == state
    before, after = stereo["renders"]
    np.testing.assert_array_equal(before.depth, after.depth)
    np.testing.assert_array_equal(before.object_index, after.object_index)
    np.testing.assert_allclose(before.transparent, after.transparent, atol=1e-6)


def test_scene_restored_on_error(stereo, monkeypatch):
    from generator.render.cycles import stereo_ir

    renderer = stereo["renderer"]
    state = _scene_state(renderer)
    calls = []

    def fail(scene, path):
        calls.append(scene.camera.name)
        assert any(o.name.startswith("opacify_ir_projector") for o in scene.objects)
        raise RuntimeError("render failed")

    monkeypatch.setattr(stereo_ir, "render_passes", fail)
    with pytest.raises(RuntimeError, match="render failed"):
        stereo_ir.render_ir_pair(renderer, stereo["desc"], stereo["settings"])
    assert calls and _scene_state(renderer) == state


def test_matched_pattern_size(stereo):
    from generator.render.cycles.stereo_ir import matched_pattern_size

    size = matched_pattern_size(stereo["desc"].camera, stereo["settings"])
    assert 96 <= size <= 256 and size % 8 == 0  # ~1 projector pixel per camera pixel at 96x72 (SETTINGS uses 128)
