"""Simulated raw sensor depth: the rule model on real renders, profiles, the stereo helpers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from generator.labels import sensor_depth as sd
from generator.recipe import SENSOR_PROFILES, SensorDepth, StereoSettings, TransparentResponse
from tests.raycast import cast, cast_far_side, world_to_pixels


def behind_depth(root, meta) -> np.ndarray:
    """Stand-in for the renderer's behind-glass pass: ray-cast the stored meshes of every object
    that is NOT transparent (table, distractors), i.e. the scene with transparent objects hidden."""
    opaque = {**meta, "objects": [o for o in meta["objects"] if not o["transparent"]]}
    return cast(root, opaque)[0].astype(np.float32)


@pytest.fixture(scope="module")
def with_behind(tiny_dataset):
    _, root, samples = tiny_dataset
    return [(s, behind_depth(root, s["meta"])) for s in samples]


def _sample_raw(s: dict, behind, settings, depth_exit=None) -> np.ndarray:
    """The rule model on a decoded sample, with the sample's own sensor stream."""
    meta = s["meta"]
    rng = sd.sensor_rng(meta["seed"], meta["index"])
    return sd.simulate_raw_depth(
        s["depth"], behind, s["mask_obj"], s["mask_tr"], meta["objects"], meta["K"], rng, settings, depth_exit
    )


def _mm(z):
    return np.rint(np.asarray(z, np.float64) * 1000).astype(np.int64)


def test_settings_validate():
    assert set(SENSOR_PROFILES) >= {"realsense_d435", "realsense_l515", "ideal"}
    assert SensorDepth().sensor.name == "realsense_d435"
    with pytest.raises(ValidationError, match="unknown sensor profile"):
        SensorDepth(profile="kinect_v9")
    with pytest.raises(ValidationError, match="sum to 1"):
        TransparentResponse(missing=0.5, behind=0.2)
    with pytest.raises(ValidationError, match="odd"):
        StereoSettings(block_size=4)
    d435 = SENSOR_PROFILES["realsense_d435"]
    assert d435.sigma(np.array(1.0)) == pytest.approx(0.0025)  # 2.5 mm at 1 m
    assert d435.sigma(np.array(2.0)) == pytest.approx(4 * 0.0025)  # grows with z²


def test_behind_stand_in_is_behind_the_glass(with_behind):
    """The ray-cast behind depth lies behind the glass surface wherever both exist (sanity of the fixture)."""
    for s, behind in with_behind:
        tr = (s["mask_tr"] > 0) & (s["depth"] > 0) & (behind > 0)
        assert tr.sum() > 20
        assert np.mean(behind[tr] > s["depth"][tr] - 1e-3) > 0.97


def test_transparent_pixels_get_zero_or_behind_depth(with_behind):
    settings = SensorDepth(
        profile="ideal",
        transparent={"missing": 0.5, "behind": 0.5, "object_uniform": 0.0, "region_px": 6, "far_side": 0, "mix": 1},
    )
    seen = {"zero": 0, "behind": 0}
    for s, behind in with_behind:
        raw = _sample_raw(s, behind, settings)
        assert raw.dtype == np.uint16 and raw.shape == s["depth"].shape
        raw = raw.astype(np.int64)
        tr = (s["mask_tr"] > 0) & (s["depth"] > 0)
        is_zero, is_behind = raw[tr] == 0, raw[tr] == _mm(behind[tr])
        assert np.all(is_zero | is_behind)
        seen["zero"] += int(is_zero.sum())
        seen["behind"] += int((is_behind & (raw[tr] > 0)).sum())
        rest = ~(s["mask_tr"] > 0)
        np.testing.assert_array_equal(raw[rest], _mm(s["depth"][rest]))  # ideal sensor: GT in mm off the glass
    assert seen["zero"] > 20 and seen["behind"] > 20  # both outcomes really happen


def test_behind_return_known_answers():
    """front + mix * (target - front), target = the far side or what is behind; 0 without a target."""
    depth = np.array([[0.8, 0.8, 0.8, 0.8, 0.0]])
    behind = np.array([[1.2, 1.2, 0.0, 1.2, 1.2]])
    exit_ = np.array([[0.86, 0.86, 0.86, 0.0, 0.0]])
    out = sd.Outcomes(
        code=np.full((1, 5), sd.BEHIND, np.uint8),
        far_side=np.array([[True, False, True, True, True]]),
        mix=np.array([[0.5, 0.25, 1.0, 1.0, 1.0]], np.float32),
    )
    z = sd.behind_return(depth, behind, exit_, out)
    # far side half way; a quarter of the way to the table; the far side with nothing behind it;
    # no far side known -> the table; no front surface -> nothing
    np.testing.assert_allclose(z, [[0.83, 0.9, 0.86, 1.2, 0.0]], atol=1e-7)
    np.testing.assert_allclose(sd.behind_return(depth, behind, None, out), [[1.0, 0.9, 0.0, 1.2, 0.0]], atol=1e-7)


@pytest.mark.slow
def test_behind_returns_follow_the_geometry(tiny_dataset):
    """With the far side as every target and a fixed mix, each behind return sits that far along
    the ray from the glass surface to the ray-cast far side of the glass (ideal sensor, mm)."""
    _, root, samples = tiny_dataset
    settings = SensorDepth(
        profile="ideal",
        transparent={"missing": 0.0, "behind": 1.0, "far_side": 1.0, "mix": 0.5, "object_uniform": 1.0},
    )
    checked = 0
    for s in samples:
        meta = s["meta"]
        far = cast_far_side(root, meta).astype(np.float32)
        behind = behind_depth(root, meta)
        raw = _sample_raw(s, behind, settings, depth_exit=far)
        tr = (s["mask_tr"] > 0) & (s["depth"] > 0) & (far > 0)
        expected = s["depth"][tr] + 0.5 * (far[tr] - s["depth"][tr])
        np.testing.assert_allclose(raw[tr].astype(float) / 1000, expected, atol=0.0006)
        thick = tr & (far > s["depth"] + 0.01) & (behind > 0)
        assert np.all(raw[thick] < _mm(behind[thick]))  # in the glass, short of what is behind it
        checked += int(thick.sum())
    assert checked > 20


def test_no_behind_pass_means_glass_returns_nothing(tiny_dataset):
    for s in tiny_dataset[2]:
        meta = s["meta"]
        raw = sd.simulate_raw_depth(
            s["depth"], None, s["mask_obj"], s["mask_tr"], meta["objects"], meta["K"], np.random.default_rng(0)
        )
        assert raw.dtype == np.uint16
        assert np.all(raw[s["mask_tr"] > 0] == 0)
        assert (raw[(s["mask_tr"] == 0) & (s["depth"] > 0)] > 0).mean() > 0.6


def test_opaque_pixels_are_gt_plus_noise_within_3_sigma(with_behind):
    settings = SensorDepth(profile="realsense_d435")
    p = settings.sensor
    errs, sigmas = [], []
    for s, behind in with_behind:
        meta = s["meta"]
        raw = _sample_raw(s, behind, settings)
        z = s["depth"].astype(np.float64)
        opaque = (s["mask_tr"] == 0) & (z > 0)
        returned = opaque & (raw > 0)
        assert returned.sum() > 0.6 * opaque.sum()  # dropouts are the exception
        err = sd.raw_to_metres(raw, p)[returned] - z[returned]
        bound = 3 * p.sigma(z[returned]) + p.quantization_error(z[returned], meta["K"][0][0], meta["width"]) + 0.0005
        assert np.mean(np.abs(err) <= bound) > 0.99
        errs.append(err)
        sigmas.append(p.sigma(z[returned]))
    err, sigma = np.concatenate(errs), np.concatenate(sigmas)
    # the noise is really there and has the profile's size (σ² + mm rounding²/12)
    expected = np.sqrt(np.mean(sigma**2) + 0.001**2 / 12)
    assert 0.6 * expected < err.std() < 1.6 * expected


def test_range_limits_respected():
    p = SENSOR_PROFILES["realsense_d435"]
    depth = np.tile(np.linspace(0.05, 14.0, 400, dtype=np.float32), (8, 1))
    zeros = np.zeros(depth.shape, np.uint16)
    K = np.array([[400.0, 0, 199.5], [0, 400.0, 3.5], [0, 0, 1]])
    raw = sd.simulate_raw_depth(depth, None, zeros, zeros.astype(np.uint8), [], K, np.random.default_rng(1))
    z = sd.raw_to_metres(raw, p)
    valid = raw > 0
    assert np.all(z[valid] >= p.min_depth_m) and np.all(z[valid] <= p.max_depth_m)
    assert not valid[depth < p.min_depth_m * 0.9].any() and not valid[depth > p.max_depth_m * 1.1].any()
    assert valid[(depth > 0.4) & (depth < 8)].mean() > 0.9


def test_deterministic_per_seed(synthetic):
    s = synthetic[2][0]
    meta = s["meta"]
    settings = SensorDepth(transparent={"missing": 0.3, "behind": 0.7, "object_uniform": 0.0})
    behind = np.where(s["depth"] > 0, s["depth"] + 0.05, 0)

    def run(seed):
        return sd.simulate(
            s["depth"],
            behind,
            s["mask_obj"],
            s["mask_tr"],
            meta["objects"],
            meta["K"],
            sd.sensor_rng(meta["seed"], seed),
            settings,
        )

    a, b, c = run(meta["index"]), run(meta["index"]), run(meta["index"] + 100)
    np.testing.assert_array_equal(a.raw_mm, b.raw_mm)
    np.testing.assert_array_equal(a.outcome, b.outcome)
    assert not np.array_equal(a.raw_mm, c.raw_mm)
    stats = a.stats(s["mask_tr"])
    assert stats["transparent_missing"] + stats["transparent_behind"] == pytest.approx(1.0)


def test_stereo_model_refuses_a_distorted_camera():
    """The IR pair is rendered as a rectified pinhole pair: with lens distortion its depth would not
    line up with the distorted RGB image, so the recipe fails before any render, naming the field."""
    from conftest import tiny_recipe

    from generator.recipe import RecipeError

    distorted = {"distortion": {"model": "opencv", "coeffs": [-0.1, 0.01, 0.0, 0.0]}}
    with pytest.raises(RecipeError) as err:
        tiny_recipe(outputs=["transparent", "depth_raw"], sensor_depth={"model": "stereo"}, camera=distorted)
    assert err.value.problems[0][:2] == ("sensor_depth.model", "stereo") and "distortion" in str(err.value)
    tiny_recipe(outputs=["transparent", "depth_raw"], sensor_depth={"model": "rule"}, camera=distorted)
    tiny_recipe(outputs=["transparent", "depth_raw"], sensor_depth={"model": "stereo"})


def test_edge_dropout_only_near_discontinuities():
    depth = np.full((40, 60), 0.6, np.float32)
    depth[:, 30:] = 1.2  # one vertical step edge at column 30
    profile = SENSOR_PROFILES["realsense_d435"].model_copy(
        update={"hole_density": 0.0, "edge_dropout": 1.0, "edge_width_px": 2}
    )
    raw = sd.apply_profile(depth, profile, 60.0, np.random.default_rng(3))
    cols = np.nonzero((raw == 0).any(axis=0))[0]
    assert cols.min() >= 27 and cols.max() <= 32  # the 1-px edge pixels dilated by 2
    assert np.all(raw[:, 26] > 0) and np.all(raw[:, 33] > 0)
    assert np.all(raw[:, 29:31] == 0)


def test_speckle_holes_are_seeded_and_sparse():
    depth = np.full((100, 100), 0.8, np.float32)
    profile = SENSOR_PROFILES["realsense_d435"]
    a = sd.apply_profile(depth, profile, 100.0, np.random.default_rng(5))
    b = sd.apply_profile(depth, profile, 100.0, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    holes = (a == 0).mean()
    assert 0 < holes < 0.05


# -- active stereo --------------------------------------------------------------------------------
def _shifted_pair(disparity: float, h=96, w=160, seed=0):
    """A rectified pair of a fronto-parallel plane: right(x) = left(x + d)."""
    tex = sd.dot_pattern(w + 64, h, np.random.default_rng(seed), density=0.15, dot_px=1.2)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    left = tex[:, :w]
    right = cv2.remap(tex, xs + np.float32(disparity), ys, cv2.INTER_LINEAR)
    return left, right


@pytest.mark.parametrize("disparity", [8.0, 12.5, 20.25])
def test_stereo_depth_recovers_known_disparity(disparity):
    fx, baseline = 110.0, 0.055
    left, right = _shifted_pair(disparity)
    z = sd.stereo_depth(left, right, fx, baseline, min_depth_m=0.15, max_depth_m=5.0)
    assert z.dtype == np.float32
    truth = fx * baseline / disparity
    valid = z > 0
    assert valid.mean() > 0.5
    rel = np.abs(z[valid] - truth) / truth
    assert np.median(rel) < 0.02 and np.percentile(rel, 95) < 0.04
    # in disparity (what the matcher measures): SGBM's subpixel fit is biased ("pixel locking")
    # by up to ~0.25 px at half-pixel shifts, as on real sensors
    d = fx * baseline / z[valid]
    assert abs(np.median(d) - disparity) < 0.25 and np.percentile(np.abs(d - disparity), 95) < 0.5


def test_stereo_raw_depth_is_uint16_mm_and_fails_without_texture():
    K = np.array([[110.0, 0, 79.5], [0, 110.0, 47.5], [0, 0, 1]])
    left, right = _shifted_pair(12.0)
    settings = SensorDepth(model="stereo", profile="realsense_d415")
    raw = sd.stereo_raw_depth(left, right, K, settings)
    assert raw.dtype == np.uint16
    truth_mm = 110.0 * 0.055 / 12.0 * 1000
    assert abs(np.median(raw[raw > 0]) - truth_mm) < 0.01 * truth_mm
    flat = np.full_like(left, 0.5)  # glass-like: no projected texture -> nothing to match
    assert (sd.stereo_raw_depth(flat, flat, K, settings) > 0).mean() < 0.05


def test_dot_pattern_seeded():
    a = sd.dot_pattern(64, 48, np.random.default_rng(4), density=0.1)
    b = sd.dot_pattern(64, 48, np.random.default_rng(4), density=0.1)
    c = sd.dot_pattern(64, 48, np.random.default_rng(5), density=0.1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.min() >= 0 and a.max() == pytest.approx(1.0)
    assert 0.02 < (a > 0.3).mean() < 0.5


def test_right_camera_gives_disparity_f_b_over_z():
    from generator.scene.view.camera import look_at

    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    left = look_at((0.3, -0.5, 0.4), (0, 0, 0))
    right = sd.right_camera(left, 0.05)
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (20, 3))
    uv_l, z_l = world_to_pixels(K, left, pts)
    uv_r, z_r = world_to_pixels(K, right, pts)
    np.testing.assert_allclose(z_l, z_r, atol=1e-9)  # same orientation: same z
    np.testing.assert_allclose(uv_l[:, 1], uv_r[:, 1], atol=1e-9)  # rectified: same rows
    np.testing.assert_allclose(uv_l[:, 0] - uv_r[:, 0], 300.0 * 0.05 / z_l, rtol=1e-9)


def test_docs_list_every_profile_and_setting():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "depth-completion.md").read_text()
    for name in SENSOR_PROFILES:
        assert f"`{name}`" in text
    for field in TransparentResponse.model_fields:
        assert f"`transparent.{field}`" in text
    for field in StereoSettings.model_fields:
        assert f"stereo.{field}`" in text
