"""Raw sensor depth wired into real renders, the behind-glass pass, and `opacify eval`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import decode, tiny_recipe
from raycast import cast, cast_far_side

from generator.cli import main
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify
from generator.image_codecs import decode_png
from generator.recipe import SENSOR_PROFILES
from generator.render.base import DEPTH_BEHIND, LABELS
from generator.render.cycles.session import CyclesRenderer
from generator.scene.description import SceneDescription

pytestmark = pytest.mark.render

OUTPUTS = ["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "depth_raw"]


@pytest.fixture(scope="module")
def raw_dataset(tmp_path_factory):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        name="raw",
        samples=2,
        views_per_scene=1,
        outputs=OUTPUTS,
        sensor_depth={"profile": "realsense_d435", "transparent": {"missing": 0.5, "behind": 0.5}},
    )
    out = tmp_path_factory.mktemp("raw")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return recipe, out, list(read_samples(out))


@pytest.fixture(scope="module")
def sensor_passes(raw_dataset):
    """Each sample of raw_dataset rendered again for its sensor passes: [(sample, meta, RawRender)]."""
    _, root, samples = raw_dataset
    renderer = CyclesRenderer(root)
    try:
        out = []
        for s in samples:
            meta = json.loads(s["meta.json"])
            raw = renderer.render(SceneDescription.model_validate(meta["scene"]), {LABELS, DEPTH_BEHIND})
            out.append((s, meta, raw))
        return out
    finally:
        renderer.close()


def test_behind_glass_pass_matches_ray_cast_without_glass(raw_dataset, sensor_passes):
    root = raw_dataset[1]
    for s, meta, raw in sensor_passes:
        ref, ids, _, _ = cast(root, meta, skip_transparent=True)
        mask_tr = decode_png(s["mask_tr.png"]) == 1
        both = mask_tr & (ref > 0) & (raw.depth_behind > 0)
        assert both.sum() > 30
        rel = np.abs(raw.depth_behind[both] - ref[both]) / ref[both]
        assert np.median(rel) < 1e-3, "behind-glass depth must be the surface behind the glass"
        gt = decode_png(s["mask_obj.png"])
        assert np.all(raw.depth_behind[mask_tr] >= 0)
        assert np.mean(raw.depth_behind[mask_tr & (ref > 0)] > raw.depth[mask_tr & (ref > 0)]) > 0.95
        assert gt.shape == raw.depth_behind.shape


def test_far_side_pass_matches_ray_cast(raw_dataset, sensor_passes):
    """depth_exit (depth peeling in Cycles) is the farthest glass surface before the first opaque one."""
    root = raw_dataset[1]
    for s, meta, raw in sensor_passes:
        ref = cast_far_side(root, meta)
        mask_tr = decode_png(s["mask_tr.png"]) == 1
        both = mask_tr & (ref > 0) & (raw.depth_exit > 0)
        assert both.sum() > 30 and both.sum() > 0.9 * (mask_tr & (ref > 0)).sum()
        err = np.abs(raw.depth_exit[both] - ref[both])
        print(f"far side vs ray cast: median {np.median(err) * 1000:.3f} mm, within 2 mm {np.mean(err < 0.002):.3f}")
        assert np.median(err) < 5e-4 and np.mean(err < 0.002) > 0.95
        depth = decode(s)["depth"]
        inside = both & (raw.depth_behind > 0)
        assert np.all(raw.depth_exit[inside] >= depth[inside] - 1e-4)  # between the front surface ...
        assert np.all(raw.depth_exit[inside] <= raw.depth_behind[inside] + 1e-4)  # ... and what is behind
        assert np.all(raw.depth_exit[~mask_tr] == 0)


def test_raw_depth_member(raw_dataset):
    recipe, root, samples = raw_dataset
    assert verify(root) == []
    outcomes = set()
    for s in samples:
        d = decode(s)
        raw = decode_png(s["depth_raw.png"])
        assert raw.dtype == np.uint16 and raw.shape == d["depth"].shape
        entry = d["meta"]["depth_raw"]
        assert entry["model"] == "rule" and entry["unit_m"] == 0.001 and entry["invalid"] == 0
        z = raw.astype(float) / 1000
        tr, opaque = d["mask_tr"] == 1, (d["mask_tr"] == 0) & (d["depth"] > 0) & (raw > 0)
        profile = SENSOR_PROFILES["realsense_d435"]
        err = np.abs(z[opaque] - d["depth"][opaque])
        assert np.mean(err < 3 * profile.sigma(d["depth"][opaque]) + 0.002) > 0.99
        # on glass the sensor returns nothing or something clearly behind the glass surface
        valid_tr = tr & (raw > 0)
        assert np.all(z[valid_tr] > d["depth"][valid_tr] - 0.005)
        outcomes |= {
            "missing" if entry["stats"]["transparent_missing"] > 0 else "",
            "behind" if entry["stats"]["transparent_behind"] > 0 else "",
        }
    assert {"missing", "behind"} <= outcomes


def test_eval_command(raw_dataset, tmp_path):
    _, root, samples = raw_dataset
    perfect, sensor = tmp_path / "perfect", tmp_path / "sensor"
    perfect.mkdir(), sensor.mkdir()
    for s in samples:
        d = decode(s)
        np.save(perfect / f"{s['__key__']}.npy", d["depth"])
        (sensor / f"{s['__key__']}.png").write_bytes(s["depth_raw.png"])
    assert main(["eval", str(perfect), str(root)]) == 0
    result = json.loads((perfect / "metrics.json").read_text())
    assert result["samples"] == len(samples)
    assert result["regions"]["all"]["rmse"] == pytest.approx(0, abs=1e-6)
    assert result["regions"]["all"]["delta_1.05"] == pytest.approx(1.0)
    assert main(["eval", str(sensor), str(root), "--region", "tr"]) == 0
    result = json.loads((sensor / "metrics.json").read_text())["regions"]
    assert result["tr"]["rmse"] > 2 * result["non_tr"]["rmse"], "raw depth must fail on the glass"
    assert result["tr"]["delta_1.05"] < result["non_tr"]["delta_1.05"] - 0.3
    assert main(["eval", str(tmp_path / "nothing"), str(root)]) == 2


def test_stereo_model_through_the_pipeline(tmp_path):
    """`sensor_depth.model: stereo` renders the IR pair per sample and stores SGBM's depth_raw.png."""
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        name="stereo",
        samples=1,
        views_per_scene=1,
        outputs=OUTPUTS,
        sensor_depth={"model": "stereo", "stereo": {"samples": 8}},
    )
    summary = run(recipe, tmp_path / "out")
    assert summary.failed == 0, summary.failures
    (s,) = list(read_samples(tmp_path / "out"))
    d = decode(s)
    raw = decode_png(s["depth_raw.png"])
    assert raw.dtype == np.uint16 and raw.shape == d["depth"].shape
    meta = d["meta"]
    assert meta["depth_raw"]["model"] == "stereo" and meta["timings"]["render_ir_pair_s"] > 0
    table = (d["mask_obj"] == max(o["id"] for o in meta["objects"])) & (raw > 0)  # the table is the last id
    assert table.sum() > 200
    rel = np.abs(raw[table] / 1000 - d["depth"][table]) / d["depth"][table]
    assert np.median(rel) < 0.05
