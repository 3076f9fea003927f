"""render.quality: adaptive sampling, denoiser settings and the opaque twin's own samples,
noise threshold, prefilter and light paths are validated, recorded in meta.json with the samples each
image took, and never touch the labels (byte-identical depth, normals, masks: they come from a
1-sample geometry pass)."""

from __future__ import annotations

import json

import pytest
from conftest import render_fixture, render_tiny, tiny_recipe

from generator.recipe import RecipeError, recipe_from_dict
from generator.scene import sampling
from generator.scene.assets import NamingStore

LABELS = ("depth.exr", "normal.exr", "mask_obj.png", "mask_tr.png")
LOW_TWIN = {"max_bounces": 4, "diffuse_bounces": 1, "glossy_bounces": 2, "transmission_bounces": 0}
CHEAP_TWIN = {
    "opaque_light_paths": LOW_TWIN,
    "opaque_samples": 16,
    "opaque_noise_threshold": 0.1,
    "opaque_denoise_prefilter": "fast",
}


@pytest.mark.parametrize(
    "quality, field",
    [
        ({"noise_threshold": 0}, "render.quality.noise_threshold"),
        ({"noise_threshold": 1.0}, "render.quality.noise_threshold"),
        ({"min_samples": 64}, "render.quality.min_samples"),  # more than render.samples (32)
        ({"denoise_prefilter": "best"}, "render.quality.denoise_prefilter"),
        ({"denoise_quality": "ultra"}, "render.quality.denoise_quality"),
        ({"opaque_light_paths": {"glossy_bounces": -1}}, "render.quality.opaque_light_paths.glossy_bounces"),
        ({"environment_map": 16}, "render.quality.environment_map"),
        ({"environment_map": "auto"}, "render.quality.environment_map"),
        ({"opaque_samples": 0}, "render.quality.opaque_samples"),
        ({"opaque_samples": 4, "min_samples": 8}, "render.quality.opaque_samples"),  # under the minimum
        ({"opaque_noise_threshold": 1.0}, "render.quality.opaque_noise_threshold"),
        ({"opaque_denoise_prefilter": "best"}, "render.quality.opaque_denoise_prefilter"),
    ],
)
def test_bad_quality_settings_name_the_field(quality, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"render": {"samples": 32, "quality": quality}})
    assert field in [p[0] for p in err.value.problems], err.value


def test_the_default_quality_leaves_descriptions_as_they_were_and_a_set_one_is_stored():
    plain = sampling.describe(recipe_from_dict({}), sampling.sample_scene(recipe_from_dict({}), 0, NamingStore()), 0)
    assert "quality" not in json.loads(plain.model_dump_json())["render"]  # Blender's defaults: not written
    assert plain.render.settings.noise_threshold == 0.01 and plain.render.settings.denoise_prefilter == "accurate"
    tuned = recipe_from_dict({"render": {"quality": {"noise_threshold": 0.05, "opaque_light_paths": LOW_TWIN}}})
    desc = sampling.describe(tuned, sampling.sample_scene(tuned, 0, NamingStore()), 0)
    stored = json.loads(desc.model_dump_json())["render"]["quality"]
    assert stored["noise_threshold"] == 0.05 and stored["opaque_light_paths"]["glossy_bounces"] == 2


# -- the real Cycles ---------------------------------------------------------------------------


def _render(tmp_path_factory, name: str, quality: dict):
    recipe = tiny_recipe(samples=2, render={"samples": 64, "denoise": True, "quality": quality})
    _, out, samples = render_tiny(recipe, tmp_path_factory.mktemp(name))
    from generator.dataset.reader import read_samples

    return {s["__key__"]: s for s in read_samples(out)}, samples


@render_fixture(scope="module")
def qualities(tmp_path_factory):
    """The same two samples rendered at the default quality, with a loose noise target, with a
    cheaper opaque twin (light paths, samples, threshold, prefilter), and with Blender's automatic
    importance map of the HDR."""
    return {
        "default": _render(tmp_path_factory, "default", {}),
        "loose": _render(tmp_path_factory, "loose", {"noise_threshold": 0.1, "min_samples": 4}),
        "twin": _render(tmp_path_factory, "twin", CHEAP_TWIN),
        "automatic map": _render(tmp_path_factory, "automatic", {"environment_map": None}),
    }


def test_labels_are_byte_identical_whatever_the_quality(qualities):
    default = qualities["default"][0]
    for name in ("loose", "twin", "automatic map"):
        other = qualities[name][0]
        assert other.keys() == default.keys()
        for key, sample in default.items():
            for member in LABELS:
                assert other[key][member] == sample[member], (name, key, member)


def test_a_noise_target_takes_fewer_samples_and_records_them(qualities):
    for name, expected in (("default", 0.01), ("loose", 0.1)):
        for s in qualities[name][1]:
            render = s["meta"]["render"]
            assert render["quality"]["noise_threshold"] == expected
            taken = render["samples_taken"]
            assert set(taken) == {"transparent", "opaque"} and all(t["max"] <= 64 for t in taken.values())
    loose = [s["meta"]["render"]["samples_taken"]["transparent"]["mean"] for s in qualities["loose"][1]]
    default = [s["meta"]["render"]["samples_taken"]["transparent"]["mean"] for s in qualities["default"][1]]
    assert max(loose) < 0.8 * min(default), (loose, default)  # a looser target stops pixels sooner
    for key, sample in qualities["default"][0].items():
        assert qualities["loose"][0][key]["transparent.png"] != sample["transparent.png"]


def test_the_twin_settings_change_the_opaque_image_only(qualities):
    """The twin's light paths, cap, threshold and prefilter hold while it renders; the next sample's glass image
    renders with the glass settings again (byte-identical to the default's)."""
    default, twin = qualities["default"][0], qualities["twin"][0]
    for key, sample in default.items():
        assert twin[key]["transparent.png"] == sample["transparent.png"]  # restored for the glass image
        assert twin[key]["opaque.png"] != sample["opaque.png"]
    for tuned, plain in zip(qualities["twin"][1], qualities["default"][1], strict=True):
        render = tuned["meta"]["render"]
        assert render["quality"]["opaque_light_paths"]["transmission_bounces"] == 0
        assert {k: render["quality"][k] for k in CHEAP_TWIN if k != "opaque_light_paths"} == {
            "opaque_samples": 16,
            "opaque_noise_threshold": 0.1,
            "opaque_denoise_prefilter": "fast",
        }
        assert (
            render["samples_taken"]["opaque"]["max"] <= 16 < plain["meta"]["render"]["samples_taken"]["opaque"]["max"]
        )
        assert render["samples_taken"]["transparent"] == plain["meta"]["render"]["samples_taken"]["transparent"]


def test_the_environment_map_setting_reaches_cycles(qualities):
    """Blender's automatic map and the default 1024-wide one sample the HDR differently: the same
    scene, other noise in both images (the expected image is the same: bench/bench_quality.py)."""
    default, automatic = qualities["default"][0], qualities["automatic map"][0]
    for key, sample in default.items():
        for image in ("transparent.png", "opaque.png"):
            assert automatic[key][image] != sample[image], (key, image)
    assert {s["meta"]["render"]["quality"]["environment_map"] for s in qualities["default"][1]} == {1024}
    assert {s["meta"]["render"]["quality"]["environment_map"] for s in qualities["automatic map"][1]} == {None}
