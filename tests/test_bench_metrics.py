"""The quality benches' scores (bench/bench_quality.py, bench/bench_stokes.py) against hand-made cases."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"


def _bench(name):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


quality, stokes = _bench("bench_quality"), _bench("bench_stokes")


def _stokes(s0, dolp, aolp_deg):
    a = np.radians(2 * np.asarray(aolp_deg, float))
    return np.stack([s0, s0 * dolp * np.cos(a), s0 * dolp * np.sin(a), np.zeros_like(s0)], -1).astype(np.float32)


def test_aolp_error_is_taken_modulo_180_degrees():
    ones = np.ones((2, 2))
    reference = _stokes(ones, 0.5 * ones, 0.5 * ones)
    errors = stokes.stokes_errors(_stokes(ones, 0.5 * ones, 179.5 * ones), reference)
    assert errors["aolp_deg"] == pytest.approx(1.0, abs=1e-3)
    assert errors["dolp_rms"] == pytest.approx(0.0, abs=1e-6) and errors["s0_rel"] == pytest.approx(0.0, abs=1e-6)


def test_stokes_errors_score_only_polarized_lit_pixels():
    s0 = np.array([[1.0, 1.0], [1.0, 0.0]])
    reference = _stokes(s0, np.array([[0.3, 0.05], [0.05, 0.5]]), np.zeros((2, 2)))
    noisy = _stokes(1.1 * s0, np.array([[0.4, 0.9], [0.9, 0.9]]), np.full((2, 2), 10.0))
    errors = stokes.stokes_errors(noisy, reference)
    assert errors["share"] == pytest.approx(0.25)  # one pixel: DoLP > 0.1 and lit
    assert errors["dolp_rms"] == pytest.approx(0.1, abs=1e-5)
    assert errors["aolp_deg"] == pytest.approx(10.0, abs=1e-3)
    assert errors["s0_rel"] == pytest.approx(0.1, abs=1e-5)


def test_psnr_and_ssim_of_known_images():
    rng = np.random.default_rng(0)
    a = rng.random((32, 32)).astype(np.float32)
    assert quality.psnr(a, a) == float("inf") and quality.ssim(a, a) == pytest.approx(1.0)
    assert quality.psnr(a, a + 0.01) == pytest.approx(40.0, abs=1e-3)  # MSE 1e-4
    # the reference's own noise variance comes off the error: 1e-4 - 5e-5 leaves 5e-5, 43.01 dB
    assert quality.psnr(a, a + 0.01, noise=5e-5) == pytest.approx(10 * np.log10(2e4), abs=1e-3)
    assert quality.psnr(a, a + 0.01, noise=2e-4) == float("inf")  # all of it is the reference's
    mask = np.zeros_like(a, bool)
    mask[:4] = True
    b = a.copy()
    b[~mask] = 0.0  # only outside the mask
    assert quality.psnr(b, a, mask) == float("inf") and quality.ssim(b, a) < 0.9


def test_knee_is_the_front_point_farthest_from_the_chord():
    # (seconds, PSNR): a saturating front, one dominated point, the knee at (2, 36)
    points = [(1.0, 30.0), (2.0, 36.0), (3.0, 37.0), (6.0, 38.0), (4.0, 33.0)]
    assert quality.knee(points) == 1
    assert quality.knee([(1.0, 30.0), (2.0, 29.0)]) == 0  # one point on the front


def _grid_args(**axes):
    from types import SimpleNamespace

    unset = ("min_samples", "denoise_quality", "prefilter", "environment_map")
    unset += ("twin_samples", "twin_threshold", "twin_prefilter")
    defaults = dict.fromkeys(unset, []) | dict(thresholds=[0.05], denoise=[True], twin=["recipe"])
    return SimpleNamespace(**(defaults | dict(baseline=None, recipe_only=False) | axes))


def test_the_grid_names_what_differs_from_the_recipe(tmp_path):
    from generator.recipe import recipe_from_dict

    recipe = recipe_from_dict({"render": {"samples": 32, "denoise": True, "quality": {"min_samples": 8}}})
    before = tmp_path / "before.yaml"
    before.write_text("render:\n  samples: 32\n  quality: {noise_threshold: 0.01, environment_map: null}\n")
    settings = dict(quality.grid(_grid_args(samples=[16, 32], environment_map=[None, 1024], baseline=before), recipe))
    assert list(settings) == ["recipe", "baseline before", "16 spp, <0.05, dn, env map auto", "16 spp, <0.05, dn"] + [
        "32 spp, <0.05, dn, env map auto",
        "32 spp, <0.05, dn",
    ]
    assert settings["32 spp, <0.05, dn, env map auto"]["quality"].environment_map is None
    assert settings["32 spp, <0.05, dn"]["quality"].environment_map == 1024 == recipe.render.quality.environment_map
    baseline = settings.pop("baseline before")  # a whole setting: what the file leaves out is the default
    assert (baseline["samples"], baseline["denoise"]) == (32, True)
    assert (baseline["quality"].noise_threshold, baseline["quality"].environment_map) == (0.01, None)
    assert baseline["quality"].min_samples == 0
    assert all(s["quality"].min_samples == 8 for s in settings.values())


def test_the_grid_sets_the_twin_on_its_own():
    from generator.recipe import recipe_from_dict

    recipe = recipe_from_dict({"render": {"samples": 32, "denoise": True, "quality": {"min_samples": 8}}})
    args = _grid_args(samples=[32], twin_samples=[None, 12, 4], twin_prefilter=[None, "fast"])
    settings = dict(quality.grid(args, recipe))
    assert list(settings) == ["recipe", "32 spp, <0.05, dn", "32 spp, <0.05, dn, twin prefilter fast"] + [
        "32 spp, <0.05, dn, twin 12 spp",
        "32 spp, <0.05, dn, twin 12 spp, twin prefilter fast",
    ]  # no 4-sample twin: under the minimum of 8
    twin = settings["32 spp, <0.05, dn, twin 12 spp, twin prefilter fast"]["quality"]
    assert (twin.opaque_samples, twin.opaque_denoise_prefilter, twin.denoise_prefilter) == (12, "fast", "accurate")
    assert settings["32 spp, <0.05, dn"]["quality"].opaque_samples is None


@pytest.mark.parametrize("path", sorted((BENCH / "baselines").glob("*-before-17.yaml")), ids=lambda p: p.stem)
def test_a_shipped_baseline_is_its_recipe_with_blender_defaults(path):
    """bench/baselines/NAME-before-17.yaml: recipes/NAME.yaml's render settings with Blender's adaptive
    sampling defaults, the row the recipe's own tuned `render.quality` is measured against."""
    from generator.recipe import Quality, load_recipe

    recipe = load_recipe(BENCH.parent / "recipes" / f"{path.name.removesuffix('-before-17.yaml')}.yaml")
    before = quality.baseline(str(path), recipe)
    assert before != quality.setting(recipe.render)
    assert before["quality"].noise_threshold == Quality().noise_threshold == 0.01  # Blender's default
    assert before["quality"].opaque_samples is None  # the twin rendered at the glass image's samples
