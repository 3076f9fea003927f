"""Where a run writes, and whether it may: --overwrite, resume of the same recipe, refusal of another.
"""

from __future__ import annotations

import json
from pathlib import Path


from generator.dataset import store as dataset
from generator.dataset import lock
from generator.dataset import target as storage
from generator.recipe import Recipe


class DatasetExistsError(RuntimeError):
    pass


def prepare_output(recipe: Recipe, root: Path, overwrite: bool) -> Recipe:
    """Refuse to mix a different recipe into an existing dataset; resume the same one. Returns the
    recipe to resume with: `recipe`, plus the outputs `opacify add` gave the dataset since."""
    root = Path(root)
    state = root / dataset.STATE / "recipe.json"
    if overwrite and root.exists():
        for name in dataset.DATASET_ENTRIES:
            _remove_entry(root / name)
    stored = json.loads(state.read_text()) if state.exists() else None
    recipe = with_added_outputs(recipe, stored)
    _refuse_other_recipe(root, stored, (root / "manifest.json").exists(), recipe)
    root.mkdir(parents=True, exist_ok=True)
    dataset.write_recipe_state(root, recipe)
    return recipe


def _remove_entry(path: Path) -> None:
    """--overwrite removes `path`; of DIR/.opacify it keeps the lock files this run holds (generator.dataset.lock)."""
    import shutil

    if path.name == dataset.STATE and path.is_dir():
        for child in path.iterdir():
            if not child.name.startswith(lock.LOCK):
                _remove_entry(child)
    elif path.is_dir():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def prepare_target(target: storage.Target, recipe: Recipe, root: Path, overwrite: bool) -> Recipe:
    """prepare_output for an fsspec target (its .opacify/recipe.json) and its local staging folder."""
    if overwrite:
        target.clear()
    state = target.read_json(f"{dataset.STATE}/recipe.json")
    recipe = with_added_outputs(recipe, state)
    _refuse_other_recipe(target.url, state, target.exists("manifest.json"), recipe)
    recipe = prepare_output(recipe, root, overwrite)
    local = Path(root) / dataset.STATE / "recipe.json"
    if state != json.loads(local.read_text()):  # new, or the sample count changed
        target.put(local, f"{dataset.STATE}/recipe.json")
    return recipe


def stored_recipe_state(root: Path, target: storage.Target | None) -> dict | None:
    """DIR/.opacify/recipe.json of the dataset a run resumes (None: a new dataset)."""
    if target is not None:
        return target.read_json(f"{dataset.STATE}/recipe.json")
    path = Path(root) / dataset.STATE / "recipe.json"
    return json.loads(path.read_text()) if path.exists() else None


def with_added_outputs(recipe: Recipe, state: dict | None) -> Recipe:
    """`recipe` with the outputs `opacify add` added to the stored dataset, when those are all it
    lacks (the samples a resume renders then get them too); else `recipe` as it is."""
    from generator.run.add import ADDABLE
    from generator.recipe import OUTPUTS

    if state is None:
        return recipe
    added = [o for o in state["recipe"].get("outputs", []) if o not in recipe.outputs]
    if not added or not set(added) <= set(ADDABLE):
        return recipe
    extended = recipe.model_copy(update={"outputs": [o for o in OUTPUTS if o in recipe.outputs or o in added]})
    return extended if dataset.recipe_fingerprint(extended) == state["fingerprint"] else recipe


def _refuse_other_recipe(where, state: dict | None, has_manifest: bool, recipe: Recipe) -> None:
    if state is not None:
        if state["fingerprint"] != dataset.recipe_fingerprint(recipe):
            raise DatasetExistsError(f"{where} holds a dataset made from a different recipe "
                                     f"({_recipe_differences(state['recipe'], recipe)}); {_advice(where, state, recipe)}")
    elif has_manifest:
        raise DatasetExistsError(f"{where} holds a dataset without resume state (.opacify/recipe.json); choose "
                                 "another --out, or pass --overwrite to delete it and start over")


def _advice(where, state: dict, recipe: Recipe) -> str:
    """What to do instead: `opacify add` when the new recipe only asks for outputs it can add."""
    from generator.run.add import ADDABLE

    stored_outputs = state["recipe"].get("outputs", [])
    new = [o for o in recipe.outputs if o not in stored_outputs]
    without_new = recipe.model_copy(update={"outputs": [o for o in recipe.outputs if o not in new]})
    if new and set(new) <= set(ADDABLE) and dataset.recipe_fingerprint(without_new) == state["fingerprint"]:
        return (f"to give its samples {', '.join(new)}, run `opacify add {where} --outputs {' '.join(new)}` "
                "(then this run resumes it), or choose another --out")
    return ("resume it with the recipe it was made with, choose another --out, or pass --overwrite to delete it "
            "and start over")


def _recipe_differences(stored: dict, recipe: Recipe, limit: int = 4) -> str:
    """The first recipe fields that differ, as `path: stored -> new`."""
    def flat(value, prefix=""):
        if isinstance(value, dict):
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}.").items()}
        return {prefix.rstrip("."): value}

    old, new = flat({**stored, "samples": None}), flat({**recipe.model_dump(mode="json"), "samples": None})
    diffs = [f"{k}: {old.get(k, '(unset)')!r} -> {new.get(k, '(unset)')!r}"
             for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    more = f", and {len(diffs) - limit} more" if len(diffs) > limit else ""
    return "differs in " + ", ".join(diffs[:limit]) + more if diffs else "other settings"


def _output(out, staging, workers: int, backend: str) -> tuple[Path, storage.Target | None]:
    """The local folder a run writes into, and the fsspec target it publishes to (None: `out` is local)."""
    if not storage.is_url(out):
        if staging is not None:
            raise ValueError("staging is only for an fsspec URL out; a local out folder is its own staging")
        return Path(out), None
    target = storage.Target(out)
    if target.in_process and (workers > 1 or backend == "ray"):
        raise ValueError(f"{out}: a memory:// filesystem exists only in this process; use workers=1")
    return (Path(staging) if staging is not None else storage.default_staging(out)), target


