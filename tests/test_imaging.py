"""Exposure and the sensor model (generator.imaging): metering rules, one exposure for both images of
the pair, the Poisson-Gaussian noise line, and — on real renders — unclipped pictures with labels
untouched by exposure."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_recipe

from generator.imaging import develop, exposure, sensor
from generator.recipe import CameraSensor, CameraSettings, Exposure, RecipeError, recipe_from_dict


def _camera(**fields) -> CameraSettings:
    return CameraSettings.model_validate(fields)


# ------------------------------------------------------------------------------------------ metering
def test_auto_exposure_brings_the_log_mean_to_the_key():
    image = np.full((48, 64, 3), 0.02, np.float32)
    m = exposure.meter(image, Exposure(highlight_max=16.0), 0.0)
    assert m["ev"] == pytest.approx(np.log2(0.18 / (0.02 + 1e-4)), abs=1e-6)
    assert np.exp(np.mean(np.log(exposure.luminance(image * m["scale"])))) == pytest.approx(0.18, rel=0.01)
    assert not m["highlight_limited"]


def test_highlight_protection_wins_over_the_key_and_the_offset():
    image = np.full((100, 100, 3), 0.01, np.float32)
    image[:5] = [4.0, 1.0, 0.5]  # 5 % of the frame is a bright red highlight
    m = exposure.meter(image, Exposure(), 2.0)
    assert m["highlight_limited"]
    exposed = image * m["scale"]
    assert np.percentile(exposed.max(-1), 99.5) <= 0.98 + 1e-6
    assert m["ev"] < m["ev_metered"] + m["ev_offset"]


def test_fixed_mode_and_limits():
    image = np.full((8, 8, 3), 1e-6, np.float32)
    assert exposure.meter(image, Exposure(mode="fixed", ev=-1.5), 0.0) == {
        "mode": "fixed",
        "ev": -1.5,
        "scale": 2**-1.5,
    }
    black = exposure.meter(np.zeros((8, 8, 3), np.float32), Exposure(ev_limits=(-4, 4)), 0.0)
    assert black["ev"] == 4.0  # a black frame meters to the top of the auto-exposure range, not to inf
    assert np.isfinite(black["scale"])


def test_ev_offset_is_seeded_per_sample():
    cam = _camera(exposure={"ev_offset": [-1.0, 1.0], "highlight_max": 16.0})
    image = np.full((8, 8, 3), 0.05, np.float32)
    a = develop.develop_pair(image, image, cam, seed=3, index=0).meta["exposure"]
    b = develop.develop_pair(image, image, cam, seed=3, index=0).meta["exposure"]
    c = develop.develop_pair(image, image, cam, seed=3, index=1).meta["exposure"]
    assert a == b and a["ev_offset"] != c["ev_offset"] and -1.0 <= c["ev_offset"] <= 1.0
    assert a["ev"] == pytest.approx(a["ev_metered"] + a["ev_offset"])


# -------------------------------------------------------------------------------------- one exposure
def test_the_pair_shares_one_exposure_metered_on_the_transparent_image():
    rng = np.random.default_rng(0)
    transparent = rng.uniform(0, 3, (24, 32, 3)).astype(np.float32)
    opaque = transparent * 0.25  # a darker twin must not get a brighter exposure of its own
    pair = develop.develop_pair(transparent, opaque, _camera(), seed=1, index=4)
    scale = pair.meta["exposure"]["scale"]
    np.testing.assert_array_equal(pair.transparent, develop.develop_image(transparent, pair.meta))
    np.testing.assert_array_equal(pair.opaque, develop.develop_image(opaque, pair.meta))
    np.testing.assert_array_equal(
        pair.opaque, develop.develop_image(opaque * scale, {**pair.meta, "exposure": {"scale": 1.0}})
    )


def test_defaults_change_nothing_but_exposure():
    rng = np.random.default_rng(1)
    image = rng.uniform(0, 1, (16, 16, 3)).astype(np.float32)
    pair = develop.develop_pair(image, image, _camera(exposure={"mode": "fixed", "ev": 0.0}), seed=0, index=0)
    from generator.image_codecs import srgb8

    np.testing.assert_array_equal(pair.transparent, srgb8(image))  # fixed 0 EV, standard: today's images
    assert pair.meta["sensor"] == {
        "white_balance_gains": [1.0, 1.0, 1.0],
        "vignetting": 0.0,
        "noise": None,
        "jpeg_quality": None,
    }


# ------------------------------------------------------------------------------------------- sensor
def test_noise_variance_follows_the_configured_line():
    """Flat grey patches: the measured variance against the mean is the Poisson-Gaussian line
    var = mean / full_well + (read / full_well)**2 (fit within 10 %)."""
    full_well, read = 2000.0, 6.0
    noise = {"full_well_e": full_well, "read_noise_e": read, "independent": False}
    rng = np.random.default_rng(5)
    levels = np.array([0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 0.7])
    means, variances = [], []
    for level in levels:
        patch = np.full((200, 200, 3), level, np.float32)
        noisy = sensor.add_noise(patch, noise, rng.standard_normal(patch.shape, np.float32))
        means.append(noisy.mean())
        variances.append(noisy.var())
    slope, intercept = np.polyfit(means, variances, 1)
    assert slope == pytest.approx(1 / full_well, rel=0.10)
    assert intercept == pytest.approx((read / full_well) ** 2, rel=0.10)


def test_noise_field_is_shared_unless_independent():
    image = np.full((16, 16, 3), 0.1, np.float32)
    for independent, same in ((False, True), (True, False)):
        cam = _camera(exposure={"mode": "fixed"}, sensor={"noise": {"enabled": True, "independent": independent}})
        pair = develop.develop_pair(image, image, cam, seed=2, index=0)
        assert np.array_equal(pair.transparent, pair.opaque) == same
        assert pair.meta["sensor"]["noise"]["independent"] == independent


def test_vignetting_white_balance_and_jpeg():
    assert sensor.vignette(48, 64, 0.4)[24, 32] == pytest.approx(1.0, abs=0.01)
    assert sensor.vignette(48, 64, 0.4)[0, 0] == pytest.approx(0.6, abs=1e-6)
    params = sensor.draw(CameraSensor(white_balance_error=0.3), np.random.default_rng(0))
    gains = params["white_balance_gains"]
    assert gains[1] == 1.0 and gains[0] != 1.0 and gains[2] != 1.0
    rng = np.random.default_rng(0)
    image = (rng.uniform(0, 255, (48, 64, 3))).astype(np.uint8)
    low = sensor.jpeg(image, 20)
    assert low.shape == image.shape and low.dtype == np.uint8
    assert np.abs(low.astype(int) - image).mean() > np.abs(sensor.jpeg(image, 95).astype(int) - image).mean()


@pytest.mark.parametrize(
    "field, value",
    [
        ("exposure.ev_offset", [-20, 0]),
        ("exposure.key", 0.0),
        ("sensor.noise.full_well_e", [1.0, 10.0]),
        ("sensor.noise.read_noise_e", [-1, 2]),
        ("sensor.jpeg_quality", 0),
        ("sensor.vignetting", [0, 1.5]),
        ("framing.fill", [0.0, 0.5]),
        ("framing.fill", [0.5, 1.2]),
        ("tone", "aces"),
    ],
)
def test_bad_camera_settings_name_the_field(field, value):
    data: dict = {}
    node = data
    *parents, leaf = field.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"camera": data})
    assert f"camera.{field}" in str(err.value)


# -------------------------------------------------------------------------------- on real renders
def _render(tmp_path, name, **camera):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        name=name,
        samples=2,
        views_per_scene=1,
        environment={"strength": [40.0, 60.0]},  # deliberately over-bright: a linear clip blows it out
        render={"width": 64, "height": 48, "samples": 2, "linear_exr": True},
        camera=camera,
    )
    out = tmp_path / name
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    from generator.dataset.reader import read_samples

    return list(read_samples(out))


@pytest.mark.render
def test_metering_unclips_an_over_bright_recipe_and_leaves_labels_alone(tmp_path):
    from generator.image_codecs import decode_png, read_exr_bytes
    from generator.report.image_stats import image_stats

    metered = _render(tmp_path, "metered")
    fixed = _render(tmp_path, "fixed", exposure={"mode": "fixed", "ev": 0.0})
    for m, f in zip(metered, fixed, strict=True):
        for member in ("mask_obj.png", "mask_tr.png", "depth.exr", "normal.exr"):
            assert m[member] == f[member], member  # exposure never touches a label
        assert m["transparent.exr"] == f["transparent.exr"]  # nor the linear render
        meta = __import__("json").loads(m["meta.json"])["imaging"]
        clipped = image_stats(decode_png(m["transparent.png"]), None, None)["clipped_any"]
        blown = image_stats(decode_png(f["transparent.png"]), None, None)["clipped_any"]
        assert blown > 0.3 and clipped < 0.01, (blown, clipped)
        assert meta["exposure"]["ev"] < -2  # it took several stops down
        for image in ("transparent", "opaque"):  # one exposure for both: each PNG is its EXR developed
            linear = read_exr_bytes(m[f"{image}.exr"])["RGB"]
            np.testing.assert_array_equal(decode_png(m[f"{image}.png"]), develop.develop_image(linear, meta))


@pytest.mark.render
def test_add_linear_exr_renders_what_the_pngs_were_developed_from(tmp_path):
    import json

    from generator.dataset.reader import read_samples
    from generator.image_codecs import decode_png, read_exr_bytes
    from generator.run.add import add_outputs
    from generator.run.pipeline import run

    recipe = tiny_recipe(name="add_linear", samples=2, views_per_scene=1, render={"width": 64, "height": 48})
    out = tmp_path / "d"
    assert run(recipe, out).failed == 0
    before = list(read_samples(out))
    add_outputs(out, ["linear_exr"])
    after = list(read_samples(out))
    for old, new in zip(before, after, strict=True):
        assert {"transparent.exr", "opaque.exr"} <= set(new) and "transparent.exr" not in old
        assert new["transparent.png"] == old["transparent.png"]  # nothing else is rewritten
        meta = json.loads(new["meta.json"])["imaging"]
        for image in ("transparent", "opaque"):  # the re-render is the render the PNGs came from
            developed = develop.develop_image(read_exr_bytes(new[f"{image}.exr"])["RGB"], meta)
            stored = decode_png(new[f"{image}.png"])
            assert np.mean(developed == stored) > 0.999, image
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["recipe"]["render"]["linear_exr"] is True


def test_filter_width_is_recorded_only_when_set():
    from generator.scene.description import RenderParams

    base = dict(samples=4, denoise=False, max_bounces=4, transmission_bounces=4, caustics=False, device="cpu", seed=1)
    assert "filter_width" not in RenderParams(**base).model_dump()  # old descriptions stay byte-identical
    assert RenderParams(**base, filter_width=0.8).model_dump()["filter_width"] == 0.8
    with pytest.raises(RecipeError, match="render.filter_width"):
        recipe_from_dict({"render": {"filter_width": 0}})


@pytest.mark.render
def test_a_sharper_pixel_filter_reaches_cycles(tmp_path):
    import json

    from generator.dataset.reader import read_samples
    from generator.image_codecs import decode_png
    from generator.run.pipeline import run

    images = {}
    for width in (1.5, 0.5):
        recipe = tiny_recipe(
            name="filter", samples=1, render={"width": 64, "height": 48, "samples": 128, "filter_width": width}
        )
        out = tmp_path / str(width)
        assert run(recipe, out).failed == 0
        (sample,) = read_samples(out)
        images[width] = decode_png(sample["transparent.png"]).astype(int)
        assert json.loads(sample["meta.json"])["render"].get("filter_width", 1.5) == width

    def sharpness(image):
        return np.abs(np.diff(image, axis=1)).mean() + np.abs(np.diff(image, axis=0)).mean()

    assert sharpness(images[0.5]) > 1.05 * sharpness(images[1.5])  # the narrower filter blurs edges less
