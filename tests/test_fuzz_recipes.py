"""Fuzzed recipes: a seeded sample of bench/bench_fuzz_recipes.py's mutations of the shipped recipes
(that bench runs thousands). Every mutation either validates -- and then its scene descriptions
sample with finite K, camera and object poses that serialize as strict JSON -- or raises RecipeError
naming a field. Never another exception; through the CLI, exit 0 or 2, never a traceback. A few
valid mutations are rendered for real (32x24, 1 spp) and their meta.json parsed with a strict JSON
parser.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from generator.cli import main
from generator.recipe import RecipeError, recipe_from_dict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from bench_fuzz_recipes import RECIPES, fuzz, mutations

# seeded samples: one mutation per shipped recipe in the fast tier (a seed whose valid ones sample no
# physics), 48 with the slow tests; the bench runs 2000
FAST, SLOW = (9, 26), (48, 19)  # (count, seed)


def _strict_json(text):
    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(("count", "seed"), [FAST, pytest.param(*SLOW, marks=pytest.mark.slow)])
def test_fuzzed_recipes_validate_or_name_a_field(count, seed):
    accepted, rejected = fuzz(count, seed)
    print(f"fuzzed recipes: {accepted + rejected} mutations, {accepted} valid and sampled, {rejected} rejected")
    assert accepted + rejected == count
    assert accepted >= 2 and rejected >= 2  # both branches are exercised


@pytest.mark.slow
def test_fuzzed_recipes_through_the_cli(tmp_path, capsys):
    codes = []
    # at least 12 mutations, and on until both exits have been seen (which ones are valid shifts
    # whenever a recipe is added)
    for i, (name, data, edits) in enumerate(mutations(seed=2019, count=60)):
        if len(codes) >= 12 and {0, 2} <= set(codes):
            break
        path = tmp_path / f"m{i}.yaml"
        path.write_text(yaml.safe_dump(data))
        code = main(["validate", str(path)])  # never raises
        assert code in (0, 2), (name, edits, code)
        err = capsys.readouterr().err
        assert "Traceback" not in err
        if code == 2:
            assert "invalid recipe" in err, err
        codes.append(code)
    assert 2 in codes and 0 in codes


def _renderable(recipe) -> bool:
    """Cheap to render here: no Mitsuba, no stereo IR renders."""
    return "stokes" not in recipe.outputs and not (
        "depth_raw" in recipe.outputs and recipe.sensor_depth.model == "stereo"
    )


@pytest.mark.render
def test_valid_fuzzed_recipes_render_strict_json(tmp_path):
    from generator.dataset.reader import read_samples
    from generator.run.pipeline import run

    picked = []
    for name, data, _edits in mutations(seed=77, count=60):
        try:
            recipe = recipe_from_dict(data, base_dir=RECIPES)
        except RecipeError:
            continue
        if _renderable(recipe) and name not in {n for n, _ in picked}:
            picked.append((name, recipe.with_overrides(samples=1, render={"width": 32, "height": 24, "samples": 1})))
        if len(picked) == 3:
            break
    assert len(picked) == 3
    print("rendering fuzzed", [name for name, _ in picked])
    for i, (name, recipe) in enumerate(picked):
        out = tmp_path / f"r{i}"
        summary = run(recipe, out)
        assert summary.failed == 0, (name, summary.failures)
        samples = list(read_samples(out))
        assert len(samples) == 1
        meta = _strict_json(samples[0]["meta.json"])
        assert np.all(np.isfinite(meta["K"])) and np.all(np.isfinite(meta["cam_to_world"])), name
        assert all(np.all(np.isfinite(o["object_to_world"])) for o in meta["objects"]), name
