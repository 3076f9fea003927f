"""`opacify add DIR --outputs ...`: add modalities to an existing dataset from its stored scenes.

Each sample's meta.json holds its complete scene description, so a new modality is rendered
without touching the Cycles images. A shard is rewritten under a temporary name and renamed when
complete, its record and the manifest keep sha256 and members true, and an interrupted `add`
resumes: shards that already have the new members are skipped.

A dataset at an fsspec URL is extended the way `opacify run` writes one (generator.dataset.target):
in a local staging folder (`staging`, default the run's: target.default_staging(URL)), held with the
folder's lock. The manifest at the URL is marked `writing` meanwhile; each shard's tar is fetched into
the staging, with the assets its renders read, rewritten there and published (assets, tar, then its
record); at the end .opacify/recipe.json and manifest.json.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from generator.dataset.encode import linear_members, plane_distance_member, stokes_members
from generator.dataset.integrity import strict_json
from generator.dataset.layout import RECIPE_STATE, record_rel
from generator.dataset.lock import DatasetLock
from generator.dataset.manifest import read_manifest, write_manifest, write_recipe_state
from generator.dataset.members import member_names, recipe_member_cap
from generator.dataset.plan import ShardPlan, shard_plans
from generator.dataset.shards import read_tar_samples, write_shard
from generator.dataset.target import Target, default_staging
from generator.image_codecs import read_exr_bytes
from generator.recipe import OUTPUTS, Recipe, RecipeError
from generator.render.base import LABELS, RGB_PAIR
from generator.run.worker import check_polarization, make_polarizer, make_renderer
from generator.scene.description import SceneDescription
from generator.scene.set import environments
from generator.storage import DatasetError, StorageError

ADDABLE = ("stokes", "plane_distance", "linear_exr")  # linear_exr: render.linear_exr's transparent/opaque.exr


def add_outputs(
    root: str | Path | Target,
    outputs: list[str],
    progress: Callable[[dict], None] | None = None,
    staging: Path | None = None,
) -> dict:
    """Render `outputs` for every sample of the dataset at `root` (a folder or an fsspec URL, staged in
    `staging`: see the module docstring); returns the new manifest."""
    target = Target.of(root)
    bad = [o for o in outputs if o not in ADDABLE]
    if bad:
        raise RecipeError("--outputs", [("--outputs", bad, f"modalities that can be added: {list(ADDABLE)}")])
    if target.local and staging is not None:
        raise ValueError("staging is only for an fsspec URL; a local dataset folder is its own staging")
    read_manifest(target)  # a dataset at all, before its folder is locked
    work = target.folder if target.local else Path(staging or default_staging(target.url))
    work.mkdir(parents=True, exist_ok=True)
    # one writer at a time: not while a run grows it (generator.dataset.lock); a URL's staging folder is
    # the run's, so a run and an `add` of one URL on this machine exclude each other too
    with DatasetLock(work, "opacify add") as held:
        if target.local:
            return _add_outputs_locked(target, work, outputs, progress)
        manifest = read_manifest(target)
        target.write_json("manifest.json", {**manifest, "writing": True, "writer": held.me})
        try:
            return _add_outputs_locked(target, work, outputs, progress)
        except BaseException:  # as a local `add` leaves it: the manifest of before (the next `add` resumes)
            with contextlib.suppress(OSError):
                target.write_json("manifest.json", manifest)
            raise


def _add_outputs_locked(target: Target, root: Path, outputs: list[str], progress) -> dict:
    """`root`: the dataset folder itself, or a URL's local staging folder."""
    manifest = read_manifest(target)
    recipe = Recipe.model_validate(manifest["recipe"])
    new_outputs = [o for o in OUTPUTS if o in recipe.outputs or o in outputs]
    update = {"outputs": new_outputs}
    if "linear_exr" in outputs:
        update["render"] = recipe.render.model_copy(update={"linear_exr": True})
    recipe = recipe.model_copy(update=update)
    check_polarization(recipe)
    renderers = {}
    if progress:
        progress({"event": "start", "planned": manifest["samples"], "done": 0})
    try:
        if "stokes" in outputs:
            renderers["stokes"] = make_polarizer(recipe, root)
        if "linear_exr" in outputs:  # the Cycles render again, from the stored scene and its render seed
            renderers["linear_exr"] = make_renderer("cycles", root, recipe, threads=0)
        for shard in manifest["shards"]:
            _add_to_shard(target, root, shard, recipe, outputs, renderers, progress)
    finally:
        for renderer in renderers.values():
            renderer.close()
    plans = shard_plans(recipe, manifest["planned_samples"])
    try:
        write_recipe_state(root, recipe)  # later `opacify run`s resume with the extended recipe
        target.publish(root, RECIPE_STATE)
        manifest = write_manifest(root, recipe, plans, records=target.records(plans))
        target.publish(root, "manifest.json")  # a URL's last: it lists the shards as they are now
        return manifest
    except StorageError:
        raise
    except OSError as err:  # disk full / read-only: one line naming the folder, exit 3 (cli)
        raise StorageError(root, "could not record the added outputs", err) from err


def _add_to_shard(target: Target, root: Path, shard, recipe, outputs, renderers, progress):
    path = root / shard["path"]
    if not target.local:  # the URL's tar, into the staging folder
        target.get(shard["path"], path)
    added = [o for o in outputs if o in OUTPUTS] + (["transparent", "opaque"] if "linear_exr" in outputs else [])
    wanted = set(member_names(recipe, added)) - {"meta.json"}
    samples = read_tar_samples(path, recipe_member_cap(recipe))
    if all(wanted <= set(s) for s in samples):  # done by an earlier, interrupted `add`
        for _ in samples:
            _emit(progress)
        if not target.local:
            path.unlink()
        return
    target.fetch_assets(root, samples)  # a URL's meshes and HDRs the renders read, into the staging
    for sample in samples:
        meta, desc = _stored_scene(target.name, shard, sample)
        if "stokes" in outputs or "linear_exr" in outputs:
            _environment_of(root, sample["__key__"], desc)
        if "stokes" in outputs:
            members, meta["polarization"] = stokes_members(recipe, renderers["stokes"].render(desc))
            sample.update(members)
        if "linear_exr" in outputs:
            needs = {LABELS, RGB_PAIR} if "opaque" in recipe.outputs else {LABELS}
            raw = renderers["linear_exr"].render(desc, frozenset(needs))
            sample.update(linear_members(recipe, raw.transparent, raw.opaque))
        if "plane_distance" in outputs:
            depth = read_exr_bytes(sample["depth.exr"])["Z"]
            n = read_exr_bytes(sample["normal.exr"])
            normal = np.stack([n[c] for c in "XYZ"], axis=-1)
            sample["plane_distance.exr"] = plane_distance_member(desc, depth, normal)
        sample["meta.json"] = json.dumps(meta, indent=1).encode()
        _emit(progress)
    split, number = shard["name"].removesuffix(".tar").rsplit("-", 1)
    plan = ShardPlan(split, int(number), (), recipe.views_per_scene)
    old = target.read_record(plan.name)
    if old is None:
        raise DatasetError(
            f"{target.location(record_rel(plan.name))} is missing or damaged; "
            f"opacify verify {target.name} --rebuild-manifest writes it again from the shard"
        )
    record = write_shard(root, plan, samples, old["failures"])
    assert record["keys"] == shard["keys"]
    target.publish_shard(root, record, samples)  # a URL's: assets, tar, record (a local folder: nothing to do)


def _stored_scene(root: str, shard: dict, sample: dict) -> tuple[dict, SceneDescription]:
    """A sample's meta.json and the scene it describes; damaged meta is a DatasetError naming the sample
    (before anything of the shard is rewritten)."""
    try:
        meta = strict_json(sample["meta.json"])
        return meta, SceneDescription.model_validate(meta["scene"])
    except (KeyError, TypeError, ValueError, ValidationError) as err:  # UnicodeDecodeError, JSONDecodeError
        reason = " ".join(f"{type(err).__name__}: {err}".split())[:200]
        raise DatasetError(
            f"{shard['name']}/{sample['__key__']}: meta.json is damaged ({reason}); "
            f"`opacify verify {root} --rebuild-manifest` quarantines it, then `opacify run` "
            "renders it again"
        ) from None


def _environment_of(root: Path, key: str, desc: SceneDescription) -> Path:
    """The stored scene's HDR on this machine (a bpy studio light or the dataset's own copy); the error
    names the sample, before anything of its shard is rewritten."""
    try:
        return environments.resolve_environment(desc.environment, root)
    except environments.EnvironmentAssetError as err:
        raise environments.EnvironmentAssetError(f"sample {key}: {err}") from None


def _emit(progress) -> None:
    if progress:
        progress({"event": "sample"})
