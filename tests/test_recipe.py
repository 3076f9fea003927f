"""Recipe validation: load_recipe / recipe_from_dict, overrides, and `opacify validate` / `run` exit codes."""

from __future__ import annotations

from pathlib import Path

import pydantic
import pytest
import yaml

from generator import cli
from generator.recipe import (
    DEFAULT_OUTPUTS,
    OPAQUE_PARTS,
    VESSEL_KINDS,
    CameraSettings,
    Recipe,
    RecipeError,
    RenderSettings,
    TransparentClass,
    load_recipe,
    recipe_from_dict,
)

RECIPES = sorted((Path(__file__).resolve().parents[1] / "recipes").glob("*.yaml"))


def write(tmp_path: Path, data, name: str = "recipe.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def problems_of(path: Path) -> list[tuple[str, object, str]]:
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    assert info.value.problems, "a RecipeError must list at least one problem"
    return info.value.problems


def problem_at(problems, field: str):
    found = [p for p in problems if p[0] == field]
    assert found, f"no problem reported at {field!r}; got {problems}"
    return found[0]


# ------------------------------------------------------------------------------------- good recipes


def test_empty_mapping_gives_defaults(tmp_path):
    recipe = load_recipe(write(tmp_path, {}))
    assert recipe == Recipe()
    assert recipe.outputs == list(DEFAULT_OUTPUTS) and "stokes" not in recipe.outputs


def test_valid_recipe_fields_are_read(tmp_path):
    recipe = load_recipe(
        write(
            tmp_path,
            {
                "name": "x1",
                "seed": 5,
                "samples": 12,
                "render": {"width": 64, "height": 48},
                "camera": {"distance": [0.5, 0.7]},
            },
        )
    )
    assert (recipe.name, recipe.seed, recipe.samples) == ("x1", 5, 12)
    assert (recipe.render.width, recipe.render.height) == (64, 48)
    assert recipe.camera.distance == (0.5, 0.7)


def test_bare_number_is_a_fixed_range(tmp_path):
    recipe = load_recipe(write(tmp_path, {"camera": {"distance": 0.8, "focal_mm": 50}, "transparent": {"count": 2}}))
    assert recipe.camera.distance == (0.8, 0.8)
    assert recipe.camera.focal_mm == (50, 50)
    assert recipe.transparent.count == (2, 2)


def test_mesh_folder_without_meshes_is_rejected(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecipeError) as err:
        load_recipe(write(tmp_path, {"transparent": {"mesh_folders": ["empty"]}}))
    path, value, allowed = err.value.problems[0]
    assert path == "transparent.mesh_folders.0" and value == "empty" and ".obj" in allowed


def test_existing_mesh_folder_is_resolved_relative_to_recipe(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "box.stl").write_bytes(b"solid box\nendsolid box\n")
    recipe = load_recipe(write(tmp_path, {"transparent": {"mesh_folders": ["meshes"]}}))
    assert recipe.transparent.mesh_folders == [(tmp_path / "meshes").resolve()]


@pytest.mark.parametrize("path", RECIPES, ids=[p.name for p in RECIPES])
def test_shipped_recipes_load(path):
    recipe = load_recipe(path)
    assert recipe.samples >= 1


def test_quickstart_is_shipped():
    assert any(p.name == "quickstart.yaml" for p in RECIPES)


# -------------------------------------------------------------------------------------- bad recipes


def test_unknown_top_level_key_lists_allowed_fields(tmp_path):
    field, value, allowed = problem_at(problems_of(write(tmp_path, {"sampels": 3})), "sampels")
    assert value == 3
    assert "unknown field" in allowed
    for name in ("samples", "seed", "render", "camera", "transparent"):
        assert name in allowed


def test_unknown_nested_key_lists_allowed_fields_of_that_section(tmp_path):
    _, value, allowed = problem_at(problems_of(write(tmp_path, {"render": {"widht": 64}})), "render.widht")
    assert value == 64
    assert "unknown field" in allowed
    for name in RenderSettings.model_fields:
        assert name in allowed
    assert "camera" not in allowed  # the section's fields, not the top level's


def test_unknown_key_inside_material_class_lists_class_fields(tmp_path):
    data = {"transparent": {"classes": {"glass": {"iorr": 1.5}}}}
    _, _, allowed = problem_at(problems_of(write(tmp_path, data)), "transparent.classes.glass.iorr")
    for name in TransparentClass.model_fields:
        assert name in allowed
    assert "mesh_folders" not in allowed


def test_wrong_type(tmp_path):
    _, value, allowed = problem_at(problems_of(write(tmp_path, {"render": {"width": "big"}})), "render.width")
    assert value == "big"
    assert "integer" in allowed


def test_inverted_range_names_field_value_and_rule(tmp_path):
    path = write(tmp_path, {"camera": {"distance": [1.2, 0.6]}})
    _, value, allowed = problem_at(problems_of(path), "camera.distance")
    assert list(value) == [1.2, 0.6]
    assert "min must be <= max" in allowed
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    message = str(info.value)
    assert "camera.distance" in message and "1.2" in message and "0.6" in message
    assert "min must be <= max" in message


@pytest.mark.parametrize("bad", [[], [1.0], [1.0, 2.0, 3.0], "far"])
def test_malformed_range(tmp_path, bad):
    problems = problems_of(write(tmp_path, {"camera": {"distance": bad}}))
    assert all(p[0].startswith("camera.distance") for p in problems), problems


def test_out_of_range_value(tmp_path):
    _, value, allowed = problem_at(problems_of(write(tmp_path, {"render": {"samples": 0}})), "render.samples")
    assert value == 0
    assert "1" in allowed


@pytest.mark.parametrize(
    "data, field",
    [
        ({"camera": {"elevation_deg": [10, 95]}}, "camera.elevation_deg"),
        ({"camera": {"distance": [0, 1]}}, "camera.distance"),
        ({"transparent": {"classes": {"glass": {"ior": [0.5, 1.5]}}}}, "transparent.classes.glass.ior"),
        ({"transparent": {"count": [0, 33]}}, "transparent.count"),
        ({"seed": -1}, "seed"),
        ({"name": "has space"}, "name"),
        ({"outputs": ["depth", "thermal"]}, "outputs.1"),
        ({"environment": {"blender_weight": 0, "procedural_weight": 0}}, "environment"),
    ],
)
def test_other_constraints(tmp_path, data, field):
    problem_at(problems_of(write(tmp_path, data)), field)


def test_unknown_vessel_kind(tmp_path):
    path = write(tmp_path, {"transparent": {"kinds": ["cup", "teapot"]}})
    _, value, allowed = problem_at(problems_of(path), "transparent.kinds")
    assert "teapot" in str(value)
    assert "teapot" in allowed
    for kind in VESSEL_KINDS:
        assert kind in allowed


def test_unknown_decoration(tmp_path):
    path = write(tmp_path, {"transparent": {"decorations": {"cap": 0.5, "sticker": 0.5}}})
    _, _, allowed = problem_at(problems_of(path), "transparent.decorations")
    assert "sticker" in allowed
    for part in OPAQUE_PARTS:
        assert part in allowed


def test_decoration_probability_out_of_range(tmp_path):
    path = write(tmp_path, {"transparent": {"decorations": {"cap": 1.5}}})
    problem_at(problems_of(path), "transparent.decorations")


def test_missing_mesh_folder(tmp_path):
    path = write(tmp_path, {"transparent": {"mesh_folders": ["nope"]}})
    field, value, allowed = problem_at(problems_of(path), "transparent.mesh_folders.0")
    assert value == "nope"
    assert "folder" in allowed
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    assert "transparent.mesh_folders.0" in str(info.value) and "nope" in str(info.value)


def test_missing_environment_folder(tmp_path):
    path = write(tmp_path, {"environment": {"folders": ["hdrs"]}})
    _, value, _ = problem_at(problems_of(path), "environment.folders.0")
    assert value == "hdrs"


def test_several_problems_are_all_reported(tmp_path):
    problems = problems_of(write(tmp_path, {"render": {"width": "big", "samples": 0}, "bogus": 1}))
    fields = {p[0] for p in problems}
    assert {"render.width", "render.samples", "bogus"} <= fields


def test_python_object_tag_is_rejected_and_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    path = write(tmp_path, f'name: !!python/object/apply:os.system ["touch {marker}"]\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    assert not marker.exists()
    assert info.value.problems[0][0] == "<yaml>"


def test_python_object_tag_top_level(tmp_path):
    marker = tmp_path / "pwned2"
    path = write(tmp_path, f'!!python/object/apply:os.system ["touch {marker}"]\n')
    with pytest.raises(RecipeError):
        load_recipe(path)
    assert not marker.exists()


def test_invalid_yaml_syntax(tmp_path):
    problems = problems_of(write(tmp_path, "render: {width: 64\n"))
    assert problems[0][0] == "<yaml>"


@pytest.mark.parametrize("text", ["- a\n- b\n", "42\n", "just a string\n"])
def test_non_mapping_top_level(tmp_path, text):
    field, _, allowed = problems_of(write(tmp_path, text))[0]
    assert field == "<root>"
    assert "mapping" in allowed


@pytest.mark.parametrize("text", ["[]\n", "false\n"])
def test_falsy_non_mapping_top_level(tmp_path, text):
    with pytest.raises(RecipeError):
        load_recipe(write(tmp_path, text))


def test_missing_file(tmp_path):
    problems = problems_of(tmp_path / "absent.yaml")
    assert problems[0][0] == "<file>"


def test_recipe_from_dict_rejects_non_mapping():
    with pytest.raises(RecipeError) as info:
        recipe_from_dict(["samples", 3])
    assert info.value.problems[0][0] == "<root>"


def test_recipe_is_frozen():
    recipe = Recipe()
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        recipe.samples = 5  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        CameraSettings(distance=(1, 2)).look_at_jitter = 3  # type: ignore[misc]


# --------------------------------------------------------------------------------------- overrides


def test_with_overrides():
    base = recipe_from_dict({"seed": 4, "render": {"width": 64}})
    changed = base.with_overrides(samples=3, seed=None)
    assert changed.samples == 3
    assert changed.seed == 4  # None means "not given"
    assert changed.render.width == 64
    assert base.samples == 8  # original untouched


def test_a_lower_sample_cap_takes_the_adaptive_minimum_down():
    """`--render-samples 4` on quickstart (min_samples 8) previews at 4; the recipe itself is strict."""
    quickstart = load_recipe(Path(__file__).parent.parent / "recipes" / "quickstart.yaml")
    assert quickstart.render.quality.min_samples == 8
    preview = quickstart.with_overrides(render={"samples": 4})
    assert preview.render.samples == 4 and preview.render.quality.min_samples == 4
    assert (quickstart.render.quality.opaque_samples, preview.render.quality.opaque_samples) == (12, 4)
    assert quickstart.with_overrides(render={"samples": 64}).render.quality.min_samples == 8
    with pytest.raises(RecipeError) as info:
        recipe_from_dict({"render": {"samples": 4, "quality": {"min_samples": 8}}})
    assert info.value.problems[0][0] == "render.quality.min_samples"
    twin = recipe_from_dict({"render": {"samples": 32, "quality": {"min_samples": 8, "opaque_samples": 16}}})
    assert twin.with_overrides(render={"samples": 4}).render.quality.opaque_samples == 4  # the twin's cap too
    assert twin.with_overrides(render={"samples": 64}).render.quality.opaque_samples == 16


def test_with_overrides_validates():
    with pytest.raises(RecipeError) as info:
        Recipe().with_overrides(samples=0)
    assert info.value.problems[0][0] == "samples"
    with pytest.raises(RecipeError):
        Recipe().with_overrides(seed=-3)


def test_with_overrides_keeps_resolved_folders(tmp_path):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "box.obj").write_text("v 0 0 0\n")
    recipe = load_recipe(write(tmp_path, {"transparent": {"mesh_folders": ["m"]}}))
    assert recipe.with_overrides(samples=2).transparent.mesh_folders == [(tmp_path / "m").resolve()]


# --------------------------------------------------------------------------------------------- CLI

BAD = {
    "unknown_top": {"sampels": 3},
    "unknown_nested": {"render": {"widht": 64}},
    "wrong_type": {"render": {"width": "big"}},
    "inverted": {"camera": {"distance": [1.2, 0.6]}},
    "out_of_range": {"render": {"samples": 0}},
    "kind": {"transparent": {"kinds": ["teapot"]}},
    "decoration": {"transparent": {"decorations": {"sticker": 0.5}}},
    "mesh_folder": {"transparent": {"mesh_folders": ["nope"]}},
    "tag": 'name: !!python/object/apply:os.system ["echo hi"]\n',
    "non_mapping": "- 1\n- 2\n",
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_cli_validate_bad_recipe_exits_2(tmp_path, capsys, case):
    path = write(tmp_path, BAD[case])
    assert cli.main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "invalid recipe" in err


def test_cli_validate_reports_field_on_stderr(tmp_path, capsys):
    path = write(tmp_path, BAD["inverted"])
    assert cli.main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "camera.distance" in err and "min must be <= max" in err


@pytest.mark.parametrize("path", RECIPES, ids=[p.name for p in RECIPES])
def test_cli_validate_shipped_recipes_exit_0(path, capsys):
    """Every shipped recipe validates, with the checks `run` makes before a render. Their scenes are
    sampled (and rendered) by tests/test_soak.py: here no --dry-run, which for liquids.yaml is most of
    a minute of contents physics."""
    assert cli.main(["validate", str(path), "--dry-run", "0"]) == 0
    assert "ok" in capsys.readouterr().err


def test_cli_validate_samples_the_first_scene_by_default(capsys, monkeypatch):
    from generator.scene import sampling

    sampled = []
    real = sampling.sample_scene
    monkeypatch.setattr(sampling, "sample_scene", lambda *a: sampled.append(a[1]) or real(*a))
    quickstart = next(p for p in RECIPES if p.name == "quickstart.yaml")
    assert cli.main(["validate", str(quickstart)]) == 0 and sampled == [0]
    assert cli.main(["validate", str(quickstart), "--dry-run", "0"]) == 0 and sampled == [0]
    capsys.readouterr()


@pytest.mark.parametrize("case", ["inverted", "mesh_folder", "tag"])
def test_cli_run_bad_recipe_exits_2_and_writes_nothing(tmp_path, capsys, case):
    path = write(tmp_path, BAD[case])
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    assert not out.exists() or not any(out.rglob("*"))
    assert "invalid recipe" in capsys.readouterr().err


def test_cli_run_bad_sample_override_exits_2(tmp_path, capsys):
    path = write(tmp_path, {})
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--samples", "0"]) == 2
    assert not out.exists() or not any(out.rglob("*"))


@pytest.mark.parametrize("flags", [["--shard", "1"], ["--shard", "2", "--num-shards", "2"], ["--workers", "0"]])
def test_cli_run_bad_flags_exit_2(tmp_path, capsys, flags):
    path = write(tmp_path, {})
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), *flags]) == 2
    assert not out.exists() or not any(out.rglob("*"))


def test_sensor_profiles_are_data_read_back_exactly_and_checked():
    """The built-in sensor profiles live in generator/recipe/sensor_profiles.toml: the file reads back
    into the same SensorProfile models, and a wrong field in it is named with its profile."""
    from importlib.resources import files

    from generator.recipe import sensor

    text = files("generator.recipe").joinpath(sensor.PROFILES_FILE).read_text()
    again = sensor._load_profiles(text, sensor.PROFILES_FILE)
    assert again == sensor.SENSOR_PROFILES and "realsense_d435" in again
    with pytest.raises(RecipeError) as err:
        sensor._load_profiles(text.replace("noise_a = 0.0025", 'noise_a = "loud"', 1), "profiles.toml")
    assert "realsense_d435.noise_a" in str(err.value) and "profiles.toml" in str(err.value)
