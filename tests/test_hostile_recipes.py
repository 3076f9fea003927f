"""Hostile but fair recipes and meshes: rejected with the field named, or
handled as documented -- never a traceback, never a silent garbage dataset."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from conftest import tiny_recipe

from generator.cli import main
from generator.dataset.encode import encode_sample
from generator.recipe import RecipeError, load_recipe, recipe_from_dict
from generator.scene.assets import NamingStore
from generator.scene.layout import placement
from generator.scene.objects import meshes
from generator.scene.sampling import describe, sample_scene


def _problems(data: dict) -> dict[str, str]:
    with pytest.raises(RecipeError) as err:
        recipe_from_dict(data)
    return {path: allowed for path, _, allowed in err.value.problems}


def _validate(tmp_path, text: str | bytes, capsys) -> tuple[int, str]:
    path = tmp_path / "recipe.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    code = main(["validate", str(path)])
    return code, " ".join(capsys.readouterr().err.split())  # rich wraps long lines


# -- case 1: NaN / inf -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "data, field",
    [
        ({"camera": {"distance": float("nan")}}, "camera.distance.0"),
        ({"camera": {"focal_mm": float("inf")}}, "camera.focal_mm.0"),
        ({"environment": {"strength": [float("nan"), 1]}}, "environment.strength.0"),
        (
            {"camera": {"distortion": {"model": "opencv", "coeffs": [float("nan"), 0, 0, 0]}}},
            "camera.distortion.coeffs.0",
        ),
        ({"transparent": {"height": float("nan")}}, "transparent.height.0"),
        ({"opaque_target": {"color": [0.5, float("nan"), 0.5]}}, "opaque_target.color.1"),
        ({"transparent": {"decorations": {"cap": float("inf")}}}, "transparent.decorations.cap"),
        ({"sensor_depth": {"stereo": {"projector_strength": float("inf")}}}, "sensor_depth.stereo.projector_strength"),
    ],
)
def test_nan_and_inf_are_rejected_with_the_field_named(data, field):
    problems = _problems(data)
    assert field in problems, problems
    assert "finite" in problems[field]


def test_huge_finite_numbers_cannot_overflow_into_k_or_poses():
    assert "camera.focal_mm" in _problems({"camera": {"focal_mm": 1e308}})
    assert "camera.distance" in _problems({"camera": {"distance": 1e300}})
    assert "camera.distance" in _problems({"camera": {"distance": 1e-300}})  # camera on the look-at point: NaN pose


def test_transparent_height_nan_validates_without_traceback(tmp_path, capsys):
    code, err = _validate(tmp_path, "transparent: {height: .nan}\n", capsys)
    assert code == 2 and "transparent.height" in err and "finite" in err and "Traceback" not in err


def test_meta_json_is_strict_json():
    """A NaN reaching meta.json (here a timing) fails the sample instead of writing invalid JSON."""
    from generator.render.base import RawRender

    recipe = tiny_recipe(outputs=["transparent"])
    desc = describe(recipe, sample_scene(recipe, 0, NamingStore()), 0)
    h, w = recipe.render.height, recipe.render.width
    zeros = np.zeros((h, w), np.float32)
    raw = RawRender(
        transparent=np.zeros((h, w, 3), np.float32),
        opaque=None,
        depth=zeros + 1e10,
        normal_world=np.zeros((h, w, 3), np.float32),
        object_index=zeros,
        material_index=zeros,
    )
    members = encode_sample(recipe, desc, raw, {"render_s": 1.0}, {})
    json.loads(members["meta.json"])
    with pytest.raises(ValueError, match="JSON compliant"):
        encode_sample(recipe, desc, raw, {"render_s": float("nan")}, {})


# -- case 2: fields that do not fit together ---------------------------------------------------
def test_empty_distractor_shapes_with_a_count_is_rejected(tmp_path, capsys):
    problems = _problems({"distractors": {"shapes": [], "count": 2}})
    assert "distractors.shapes" in problems and "at least one shape" in problems["distractors.shapes"]
    recipe_from_dict({"distractors": {"shapes": [], "count": 0}})  # no distractors: fine
    code, err = _validate(tmp_path, "distractors: {shapes: [], count: 2}\n", capsys)
    assert code == 2 and "distractors.shapes" in err


def test_marker_grid_larger_than_the_dictionary_is_rejected():
    grid = {"markers": {"enabled": True, "rows": 64, "cols": 64, "layout": "grid", "size_m": 0.01}}
    problems = _problems(grid)
    assert "markers.dictionary" in problems and "DICT_5X5_100 has 100 markers" in problems["markers.dictionary"]
    problems = _problems({"markers": {"enabled": True, "ids": [0, 251]}})
    assert "marker id 251 is not in DICT_5X5_100" in problems["markers.ids"]
    ok = {"markers": {**grid["markers"], "dictionary": "DICT_APRILTAG_36h10"}}  # 2320 markers
    assert "markers.dictionary" in _problems({"markers": {**ok["markers"], "rows": 64, "cols": 64}})
    recipe_from_dict({"markers": {**grid["markers"], "count": 100}})  # the first 100 cells fit


def test_aruco_sizes_match_cv2():  # the validation table is cv2's
    import cv2

    from generator.recipe import ARUCO_SIZES

    for name, size in ARUCO_SIZES.items():
        assert cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0] == size, name


def test_infinite_environment_weight_is_rejected_with_the_field_named():
    assert "environment.blender_weight" in _problems({"environment": {"blender_weight": float("inf")}})
    assert "environment.blender_weight" in _problems({"environment": {"blender_weight": 1e308}})  # sums overflow


# -- case 3: YAML alias bomb -------------------------------------------------------------------
def test_yaml_alias_bomb_is_refused_quickly(tmp_path, capsys):
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    t0 = time.perf_counter()
    code, err = _validate(tmp_path, "\n".join(lines) + "\nname: *a9\n", capsys)
    assert code == 2 and "alias" in err and "line" in err
    assert time.perf_counter() - t0 < 5


@pytest.mark.slow
def test_recursive_alias_deep_nesting_and_huge_files_are_refused(tmp_path):
    for text, words in [
        ("a: &x [1, *x]\n", "recursive"),
        ("name: " + "[" * 3000 + "]" * 3000 + "\n", "nested"),
        ("# pad\n" * 200_000, "bytes"),
    ]:
        path = tmp_path / "r.yaml"
        path.write_text(text)
        with pytest.raises(RecipeError, match=words):
            load_recipe(path)


# -- case 4: encodings, YAML errors, markup in values ------------------------------------------
def test_non_utf8_recipe_exits_2(tmp_path, capsys):
    code, err = _validate(tmp_path, b"name: caf\xe9\n", capsys)
    assert code == 2 and "UTF-8" in err and "line 1" in err


def test_malformed_yaml_names_line_and_column(tmp_path, capsys):
    code, err = _validate(tmp_path, "seed: 1\na: [1, 2\nb: 3\n", capsys)
    assert code == 2 and "line 3, column 2" in err, err


def test_rich_markup_in_values_is_printed_verbatim(tmp_path, capsys):
    code, err = _validate(tmp_path, 'transparent: {kinds: [bottle, "[/red]"]}\n', capsys)
    assert code == 2 and "[/red]" in err and "transparent.kinds" in err
    code, err = _validate(tmp_path, "camera: {distortion: {model: opencv, coeffs: [.nan, 1]}}\n", capsys)
    assert code == 2 and "nan" in err and "coeffs" in err, err


# -- case 5: inpainter hooks -------------------------------------------------------------------
HOOK_RECIPE = "markers: {{enabled: true}}\noutputs: [transparent, mask_obj, augmented]\naugment: {{inpainter: '{}'}}\n"


@pytest.mark.parametrize(
    "hook, words",
    [
        ("this:s", "standard-library"),  # importing `this` prints the Zen of Python
        ("os:system", "standard-library"),
        ("numpy:add", "not a Python function"),
        ("generator.cli:main", "cannot be called as function(image, mask)"),
        ("not_installed.diffusion:inpaint", "no module named 'not_installed'"),
    ],
)
def test_validate_checks_the_hook_as_run_does(tmp_path, capsys, hook, words):
    code, err = _validate(tmp_path, HOOK_RECIPE.format(hook), capsys)
    assert code == 2 and "augment.inpainter" in err and words in err, err
    assert "Beautiful is better than ugly" not in capsys.readouterr().out  # `this` was never imported


def test_a_good_hook_passes_validate(tmp_path, capsys):
    code, err = _validate(tmp_path, HOOK_RECIPE.format("test_inpaint:flat_grey"), capsys)
    assert code == 0, err


def test_hook_is_documented_as_executing_user_code():
    from generator.recipe import Inpainting

    assert "executes user code" in Inpainting.model_fields["inpainter"].description


# -- case 6: meshes that break cleaning, placement or the budget -------------------------------
NON_MANIFOLD_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 2 5\nf 3 4 5\n"


def _mesh_recipe(folder):
    return recipe_from_dict(
        {
            "seed": 3,
            "transparent": {"count": [3, 3], "mesh_folders": [str(folder)], "user_mesh_probability": 1.0, "kinds": []},
            "distractors": {"count": 0},
        }
    )


def _sample_all(recipe, scenes=3):
    dropped, users = [], 0
    for scene in range(scenes):
        build = sample_scene(recipe, scene, NamingStore())
        desc = describe(recipe, build, 0)
        json.dumps(desc.model_dump(mode="json"), allow_nan=False)
        dropped += build.dropped
        users += sum(o.category == "user" for o in build.objects)
    return users, dropped


def test_non_manifold_mesh_is_dropped_with_its_path(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    (folder / "fan.obj").write_text(NON_MANIFOLD_OBJ)  # three faces on one edge: not orientable
    trimesh.creation.box(extents=[0.03, 0.04, 0.05]).export(folder / "box.stl")
    users, dropped = _sample_all(_mesh_recipe(folder))
    assert users > 0
    assert any("fan.obj" in d and "2-manifold" in d for d in dropped), dropped


@pytest.mark.slow
def test_sphere_mesh_rests_instead_of_crashing(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.icosphere(subdivisions=3).export(folder / "ball.obj")  # no pose above 2 %
    users, dropped = _sample_all(_mesh_recipe(folder))
    assert users > 0 and not [d for d in dropped if "ball.obj" in d], dropped
    assert np.allclose(placement.stable_rotation(trimesh.creation.icosphere(), np.random.default_rng(0)), np.eye(3))


def test_flat_and_finely_tessellated_meshes_get_a_rest_pose_quickly():
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    assert np.allclose(placement.stable_rotation(flat, np.random.default_rng(0)), np.eye(3))
    fine = trimesh.creation.cylinder(0.05, 0.1, sections=20000)  # co-circular rims once stalled qhull
    t0 = time.perf_counter()
    rotation = placement.stable_rotation(fine, np.random.default_rng(0))
    assert np.all(np.isfinite(rotation)) and time.perf_counter() - t0 < 20


def test_huge_mesh_is_refused_before_cleaning(tmp_path, monkeypatch):
    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.icosphere(subdivisions=7).export(folder / "scan.ply")  # 327680 faces > 200000
    trimesh.creation.box(extents=[0.03, 0.04, 0.05]).export(folder / "box.stl")
    cleaned = []
    real_clean = meshes._clean
    monkeypatch.setattr(meshes, "_clean", lambda path, mesh: cleaned.append(path.name) or real_clean(path, mesh))
    t0 = time.perf_counter()
    users, dropped = _sample_all(_mesh_recipe(folder))
    assert time.perf_counter() - t0 < 30
    assert any("scan.ply" in d and "327680 faces" in d and "200000" in d for d in dropped), dropped
    assert "scan.ply" not in cleaned and users > 0
    monkeypatch.setattr(meshes, "MAX_USER_MESH_FACES", 10)  # the limit is one constant
    with pytest.raises(meshes.MeshError, match="12 faces, more than the limit of 10"):
        meshes.load_user_mesh(folder / "box.stl", 0.1)


# -- what safe_load reads silently: duplicate keys, booleans as numbers, YAML tags -------------
RECIPES = sorted((Path(__file__).resolve().parents[1] / "recipes").glob("*.yaml"))


@pytest.mark.parametrize(
    "text, field, first, second",
    [
        ("name: a\nseed: 1\nname: b\n", "name", "line 1, column 1", "line 3, column 1"),
        ("render:\n  width: 64\n  samples: 8\n  width: 128\n", "render.width", "line 2, column 3", "line 4, column 3"),
        (
            "transparent:\n  classes:\n    glass: {weight: 1, ior: [1.4, 1.5], weight: 2}\n",
            "transparent.classes.glass.weight",
            "line 3, column 13",
            "line 3, column 41",
        ),
    ],
)
def test_duplicate_keys_name_both_lines(tmp_path, capsys, text, field, first, second):
    code, err = _validate(tmp_path, text, capsys)
    assert code == 2 and f"{field}: '{first} and {second}'" in err and "once per mapping" in err, err


def test_merge_keys_may_still_override(tmp_path):
    """`<<: *base` then a key of base is YAML's own override, not a duplicate."""
    path = tmp_path / "r.yaml"
    path.write_text("transparent:\n  classes:\n    a: &a {ior: [1.4, 1.5]}\n    b: {<<: *a, ior: [1.5, 1.6]}\n")
    assert load_recipe(path).transparent.classes["b"].ior == (1.5, 1.6)
    path.write_text("transparent:\n  classes:\n    a: &a {ior: [1.4, 1.5]}\n    b: {<<: *a, ior: 1.5, ior: 1.6}\n")
    with pytest.raises(RecipeError, match="line 4, column 17 and line 4, column 27"):
        load_recipe(path)


def _duplicate_keys(node: yaml.Node) -> list[str]:
    """Keys given twice in one mapping anywhere under `node` (read from the YAML, not the loader)."""
    found = []
    if isinstance(node, yaml.MappingNode):
        keys = [k.value for k, _ in node.value if isinstance(k, yaml.ScalarNode)]
        found += [f"{k} (line {node.start_mark.line + 1})" for k in keys if keys.count(k) > 1]
    for child in node.value if isinstance(node, yaml.SequenceNode) else []:
        found += _duplicate_keys(child)
    for _, child in node.value if isinstance(node, yaml.MappingNode) else []:
        found += _duplicate_keys(child)
    return found


@pytest.mark.parametrize("path", RECIPES, ids=[p.name for p in RECIPES])
def test_shipped_recipes_have_no_duplicate_keys(path):
    assert _duplicate_keys(yaml.compose(path.read_text())) == []


def test_seed_true_is_refused(tmp_path, capsys):
    code, err = _validate(tmp_path, "seed: true\n", capsys)
    assert code == 2 and "seed: True: an integer, not a boolean" in err, err
    assert _problems({"seed": False}) == {"seed": "an integer, not a boolean"}
    recipe = recipe_from_dict({"render": {"denoise": True, "caustics": False}, "room": {"enabled": True}})
    assert recipe.render.denoise is True and recipe.room.enabled is True  # boolean fields still take booleans


@pytest.mark.parametrize(
    "data, field, meant",
    [
        ({"render": {"samples": True}}, "render.samples", "an integer"),
        ({"render": {"quality": {"opaque_samples": True}}}, "render.quality.opaque_samples", "an integer"),
        ({"camera": {"framing": {"min_markers": False}}}, "camera.framing.min_markers", "an integer"),
        ({"transparent": {"count": [True, 2]}}, "transparent.count.0", "an integer"),
        ({"camera": {"distance": [0.5, True]}}, "camera.distance.1", "a number"),
        ({"camera": {"framing": {"fill": [True, 0.5]}}}, "camera.framing.fill.0", "a number"),
        ({"transparent": {"decorations": {"cap": True}}}, "transparent.decorations.cap", "a number"),
        ({"transparent": {"classes": {"glass": {"weight": True}}}}, "transparent.classes.glass.weight", "a number"),
        ({"contents": {"kinds": {"spoon": {"count": [True, 1]}}}}, "contents.kinds.spoon.count.0", "an integer"),
    ],
)
def test_booleans_are_refused_where_a_number_is_meant(data, field, meant):
    assert _problems(data).get(field) == f"{meant}, not a boolean"


@pytest.mark.parametrize(
    "text, where, words",
    [
        ("name: !!binary aGVsbG8=\n", "name at line 1, column 7", "not a !!binary tag"),
        ("name: !!python/name:os.system\n", "name at line 1, column 7", "not a !!python/name:os.system tag"),
        ("render: {width: !custom 64}\n", "render.width at line 1, column 17", "not a !custom tag"),
        ("outputs: !!set {depth}\n", "outputs at line 1, column 10", "not a !!set tag"),
        ("!!binary aGVsbG8=\n", "line 1, column 1", "not a !!binary tag"),
        ("name: 2024-01-01\n", "name at line 1, column 7", "not the date 2024-01-01: quote it"),
        ("seed: !!int abc\n", "seed at line 1, column 7", "text that reads as !!int, not 'abc'"),
    ],
)
def test_yaml_tags_are_refused_with_line_and_column(tmp_path, capsys, text, where, words):
    code, err = _validate(tmp_path, text, capsys)
    assert code == 2 and f"<yaml>: {where!r}: " in err and words in err and "Traceback" not in err, err
