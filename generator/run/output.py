"""Where a run writes, and whether it may: --overwrite, resume of the same recipe, refusal of another."""

from __future__ import annotations

import json
from pathlib import Path

from generator.dataset import layout
from generator.dataset.manifest import read_recipe_state, recipe_fingerprint, write_recipe_state
from generator.dataset.target import Target, default_staging
from generator.recipe import OUTPUTS, Recipe
from generator.run.add import ADDABLE


class DatasetExistsError(RuntimeError):
    pass


def prepare_output(recipe: Recipe, out: Path | str | Target, overwrite: bool, staging: Path | None = None) -> Recipe:
    """Refuse to mix a different recipe into an existing dataset; resume the same one. Returns the
    recipe to resume with: `recipe`, plus the outputs `opacify add` gave the dataset since. The
    target's .opacify/recipe.json decides, then (for a URL) that of its local `staging` folder."""
    target = Target.of(out)
    root = target.folder if target.local else Path(staging)
    published = None
    for place in [target] if target.local else [target, Target(root)]:
        if overwrite:
            place.clear()
        state = read_recipe_state(place)
        published = state if place is target else published
        recipe = with_added_outputs(recipe, state)
        _refuse_other_recipe(place.name, state, place.exists("manifest.json"), recipe)
    Path(root).mkdir(parents=True, exist_ok=True)
    write_recipe_state(root, recipe)
    if not target.local and published != json.loads((Path(root) / layout.RECIPE_STATE).read_text()):
        target.publish(root, layout.RECIPE_STATE)  # new, or the sample count changed
    return recipe


def stored_recipe_state(target: Target) -> dict | None:
    """.opacify/recipe.json of the dataset a run resumes (None: a new dataset)."""
    return read_recipe_state(target)


def with_added_outputs(recipe: Recipe, state: dict | None) -> Recipe:
    """`recipe` with the outputs `opacify add` added to the stored dataset, when those are all it
    lacks (the samples a resume renders then get them too); else `recipe` as it is."""
    if state is None:
        return recipe
    added = [o for o in state["recipe"].get("outputs", []) if o not in recipe.outputs]
    if not added or not set(added) <= set(ADDABLE):
        return recipe
    extended = recipe.model_copy(update={"outputs": [o for o in OUTPUTS if o in recipe.outputs or o in added]})
    return extended if recipe_fingerprint(extended) == state["fingerprint"] else recipe


def _refuse_other_recipe(where, state: dict | None, has_manifest: bool, recipe: Recipe) -> None:
    if state is not None:
        if state["fingerprint"] != recipe_fingerprint(recipe):
            raise DatasetExistsError(
                f"{where} holds a dataset made from a different recipe "
                f"({_recipe_differences(state['recipe'], recipe)}); {_advice(where, state, recipe)}"
            )
    elif has_manifest:
        raise DatasetExistsError(
            f"{where} holds a dataset without resume state (.opacify/recipe.json); choose "
            "another --out, or pass --overwrite to delete it and start over"
        )


def _advice(where, state: dict, recipe: Recipe) -> str:
    """What to do instead: `opacify add` when the new recipe only asks for outputs it can add."""
    stored_outputs = state["recipe"].get("outputs", [])
    new = [o for o in recipe.outputs if o not in stored_outputs]
    without_new = recipe.model_copy(update={"outputs": [o for o in recipe.outputs if o not in new]})
    if new and set(new) <= set(ADDABLE) and recipe_fingerprint(without_new) == state["fingerprint"]:
        return (
            f"to give its samples {', '.join(new)}, run `opacify add {where} --outputs {' '.join(new)}` "
            "(then this run resumes it), or choose another --out"
        )
    return (
        "resume it with the recipe it was made with, choose another --out, or pass --overwrite to delete it "
        "and start over"
    )


def _recipe_differences(stored: dict, recipe: Recipe, limit: int = 4) -> str:
    """The first recipe fields that differ, as `path: stored -> new`."""

    def flat(value, prefix=""):
        if isinstance(value, dict):
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}.").items()}
        return {prefix.rstrip("."): value}

    old, new = flat({**stored, "samples": None}), flat({**recipe.model_dump(mode="json"), "samples": None})
    diffs = [
        f"{k}: {old.get(k, '(unset)')!r} -> {new.get(k, '(unset)')!r}"
        for k in sorted(set(old) | set(new))
        if old.get(k) != new.get(k)
    ]
    more = f", and {len(diffs) - limit} more" if len(diffs) > limit else ""
    return "differs in " + ", ".join(diffs[:limit]) + more if diffs else "other settings"


def _output(out, staging, workers: int, backend: str) -> tuple[Path, Target]:
    """The target a run writes, and the local folder it stages in: a local folder is its own staging."""
    target = Target(out)
    if target.local:
        if staging is not None:
            raise ValueError("staging is only for an fsspec URL out; a local out folder is its own staging")
        return target.folder, target
    if target.in_process and (workers > 1 or backend == "ray"):
        raise ValueError(f"{out}: a memory:// filesystem exists only in this process; use workers=1")
    return (Path(staging) if staging is not None else default_staging(out)), target
