"""Fuzzed recipes: seeded random mutations of the shipped recipes, each either valid -- and then its
scene descriptions sample with finite K, camera and object poses that serialize as strict JSON -- or
refused with a RecipeError naming a field. Never another exception.

    python bench/bench_fuzz_recipes.py [--count 2000] [--seed 19]

Prints how many mutations ran, were valid and sampled, were refused; exit 1 on the first mutation
that breaks the rule. tests/test_fuzz_recipes.py runs a seeded sample of the same mutations.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from generator.recipe import RecipeError, recipe_from_dict
from generator.scene.assets import NamingStore
from generator.scene.sampling import describe, sample_scene

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
SHIPPED = {p.name: yaml.safe_load(p.read_text()) for p in sorted(RECIPES.glob("*.yaml"))}

_SCALARS = [
    math.nan,
    math.inf,
    -math.inf,
    None,
    True,
    "text",
    "",
    0,
    -1,
    -0.5,
    1e308,
    -1e308,
    10**30,
    1e-320,
    2**63,
    0.5,
    7,
]


def _leaves(node, path=()):
    """Every (path) into the nested mappings/lists of a recipe, containers included."""
    yield path
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield from _leaves(child, path + (key,))


def _new_value(rng: np.random.Generator, old):
    """A hostile replacement: another type, NaN/inf, empty, out of range, nested garbage; or a
    plausible one (scaled, flipped), so that valid recipes explore the edges too."""
    choice = rng.integers(9)
    number = isinstance(old, (int, float)) and not isinstance(old, bool)
    if choice <= 1 and number:  # scaled: often still valid, sometimes out of range
        factor = float(rng.choice([0, 0.5, 2, 3, 10, 1e3, -1, 1e300]))
        return type(old)(old * factor) if isinstance(old, float) or abs(old * factor) < 2**62 else old * factor
    if choice == 2 and isinstance(old, list):
        return [] if rng.uniform() < 0.5 else old[::-1] + old  # empty, or reversed and repeated
    if choice == 3:
        return [_SCALARS[rng.integers(len(_SCALARS))] for _ in range(rng.integers(0, 4))]
    if choice == 4:
        return {"nested": {"deeper": [math.nan, {"x": math.inf}]}} if rng.uniform() < 0.5 else {}
    if choice == 5 and isinstance(old, list) and old:
        out = list(old)
        out[rng.integers(len(out))] = _SCALARS[rng.integers(len(_SCALARS))]
        return out
    if choice == 6 and isinstance(old, bool):
        return not old
    return _SCALARS[rng.integers(len(_SCALARS))]


def _set(data, path, value):
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _delete(data, path):
    node = data
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]


def mutations(seed: int = 19, count: int = 2000):
    """(name, mutated recipe data, description) with 1-3 edits each, reproducible from `seed`."""
    rng = np.random.default_rng(seed)
    names = list(SHIPPED)
    for i in range(count):
        name = names[i % len(names)]
        data = copy.deepcopy(SHIPPED[name])
        edits = []
        if rng.uniform() < 0.2:  # a section of another recipe: combinations (markers + underwater, ...)
            other = SHIPPED[names[rng.integers(len(names))]]
            key = list(other)[rng.integers(len(other))]
            data[key] = copy.deepcopy(other[key])
            edits.append(f"{key} from another recipe")
        for _ in range(rng.integers(1, 3)):
            paths = [p for p in _leaves(data) if p]
            if not paths:
                break
            path = paths[rng.integers(len(paths))]
            node = data
            for key in path:
                node = node[key]
            if rng.uniform() < 0.25:
                _delete(data, path)
                edits.append(f"del {'.'.join(map(str, path))}")
            else:
                value = _new_value(rng, node)
                _set(data, path, value)
                edits.append(f"{'.'.join(map(str, path))}={value!r}")
        yield name, data, "; ".join(edits)


def check_descriptions(recipe) -> None:
    """Sample scene 0 (up to 2 views) without rendering: finite numbers, strict JSON."""
    store = NamingStore()
    build = sample_scene(recipe, 0, store)
    for view in range(min(2, recipe.views_per_scene)):
        desc = describe(recipe, build, view)
        assert np.all(np.isfinite(desc.camera.K)) and np.all(np.isfinite(desc.camera.cam_to_world))
        assert all(np.all(np.isfinite(o.object_to_world)) for o in desc.objects)
        json.dumps(desc.model_dump(mode="json"), allow_nan=False)


def fuzz(count: int, seed: int = 19) -> tuple[int, int]:
    """(valid and sampled, refused) over `count` mutations; AssertionError naming the first that breaks
    the rule."""
    accepted, rejected = 0, 0
    for name, data, edits in mutations(seed, count):
        try:
            recipe = recipe_from_dict(data, base_dir=RECIPES)
        except RecipeError as err:
            assert err.problems, (name, edits)
            for path, _, allowed in err.problems:  # a field (or `<root>` for a non-mapping) and the rule
                assert path and allowed and (path == "<root>" or path[0].isalpha()), (name, edits, err)
            str(err)
            rejected += 1
            continue
        try:
            check_descriptions(recipe)
        except Exception as exc:
            raise AssertionError(f"{name} with {edits}: validated, then sampling raised {exc!r}") from exc
        accepted += 1
    return accepted, rejected


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=19)
    args = parser.parse_args()
    try:
        accepted, rejected = fuzz(args.count, args.seed)
    except AssertionError as err:
        print(f"FAILED: {err}")
        return 1
    total = accepted + rejected
    print(f"fuzzed recipes: {total} mutations (seed {args.seed}), {accepted} valid and sampled, {rejected} refused")
    return 0


if __name__ == "__main__":
    sys.exit(main())
