"""`opacify verify --rebuild-manifest`: the shard records and manifest.json rebuilt from the shard tars
alone (folder or URL), without ever blessing damaged or foreign data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from generator.dataset import layout
from generator.dataset.manifest import build_manifest, parse_manifest, recipe_fingerprint, recipe_state
from generator.dataset.members import member_names, recipe_member_cap
from generator.dataset.plan import ShardPlan, plan_keys, record_if_planned, shard_plans
from generator.dataset.shards import TarScan, scan_tar
from generator.dataset.staging import Staging
from generator.dataset.target import Target
from generator.recipe import Recipe
from generator.scene.assets import NamingStore
from generator.scene.sampling import describe, sample_scene
from generator.storage import DatasetError, StorageError


def rebuild_manifest(out: str | Path | Target, recipe: Recipe | None = None) -> dict:
    """Rebuild DIR/.opacify/shards/*.json and manifest.json from the shard tars alone.

    The recipe comes from `recipe` (it must agree with the samples' meta.json and the stored
    recipe, else DatasetError and nothing is written) or DIR/.opacify/recipe.json. Every member of
    every sample is decoded first (a URL's tars are downloaded one at a time). A shard whose tar reads
    whole and decodes gets a fresh record (keys, sha256, per-sample digests, dropped objects); failures
    kept in an existing record are kept, planned keys absent from the tar are simply not done (the next
    run renders them). A damaged tar (cut, undecodable or unsafe members) is never blessed: it moves to
    DIR/.opacify/quarantine/ and its record is dropped; in a local folder its whole samples go back to
    staging first. The next run re-renders only what was lost.

    Digests that survive judge the bytes: a sample whose digest differs from its shard record's is
    damaged, and a shard without a record whose sha256 differs from the old manifest's is damaged
    whole. Where neither survives, each meta.json is checked against the recipe's own description of
    the sample (K, camera pose, render seed); the returned manifest lists those shards under
    `rederived` (not written: the file equals the one the run wrote)."""
    target = Target.of(out)
    recipe, given = _rebuild_recipe(target, recipe)
    plans = shard_plans(recipe)
    expected = set(member_names(recipe))
    cap = recipe_member_cap(recipe)
    listed = _listed_digests(target)
    scans, unsigned = {}, []
    for plan in plans:
        with target.local_copy(f"shards/{plan.name}.tar") as path:
            if path is not None:
                scan = scans[plan.name] = scan_tar(path, decode=True, cap=cap)
                record = target.read_record(plan.name)
                mark_changed(scan, record)
                if not isinstance(record, dict) and not mark_unlisted(scan, listed.get(f"{plan.name}.tar")):
                    unsigned.append(plan)
    tars = [n for n in target.names("shards") if n.endswith(".tar") and not n.startswith(".")]
    problems = judge_scans(recipe, plans, scans, expected, tars)
    problems += judge_derived(recipe, [(plan, scans[plan.name]) for plan in unsigned])
    if given and problems:
        raise DatasetError(_disagreement(recipe, problems))
    step, quarantined, records = target.location(""), [], []
    try:
        if given:
            step = target.location(layout.RECIPE_STATE)
            target.write_json(layout.RECIPE_STATE, recipe_state(recipe))
        for plan in plans:
            scan, rel, record = scans.get(plan.name), layout.record_rel(plan.name), None
            step = target.location(rel)
            if scan is not None and not scan.whole:
                step = target.location(f"shards/{plan.name}.tar")
                quarantined.append(_quarantine(target, plan, expected, set(scan.damaged), cap))
                target.remove(rel)
            elif scan is not None:
                record = rebuild_record(recipe, plan, scan, target.read_record(plan.name))
                target.write_json(rel, record)
            records.append(record_if_planned(record, plan) if record else None)
        step = target.location("manifest.json")
        manifest = build_manifest(recipe, plans, records, extra={"quarantined": quarantined} if quarantined else None)
        target.write_json("manifest.json", manifest)
        # no digest survived for these: what was checked instead (said, not stored: the manifest stays as written)
        return {**manifest, "rederived": [f"{plan.name}.tar" for plan in unsigned]} if unsigned else manifest
    except StorageError:
        raise
    except OSError as err:
        raise StorageError(step, "could not rebuild the manifest", err) from err


def _quarantine(target: Target, plan: ShardPlan, expected: set[str], damaged: set[str], cap: int) -> str:
    """A damaged tar: in a local folder its whole, decodable samples back into staging (the next run packs
    them with the re-rendered rest); the tar itself moved to .opacify/quarantine/ (evidence, never blessed)."""
    rel = f"shards/{plan.name}.tar"
    if target.local:
        Staging(target.folder, plan).restage(target.folder / rel, set(plan_keys(plan)) - damaged, expected, cap)
    return target.quarantine(rel)


def _rebuild_recipe(target: Target, recipe: Recipe | None) -> tuple[Recipe, bool]:
    """The recipe of a rebuild and whether it was given; a given one must match the stored one."""
    state = target.location(layout.RECIPE_STATE)
    stored = None
    try:
        stored = target.read_json(layout.RECIPE_STATE)
        stored_recipe = Recipe.model_validate(stored["recipe"]) if stored is not None else None
    except (ValueError, KeyError, TypeError) as err:
        if recipe is None:
            raise DatasetError(
                f"{state} is unreadable ({type(err).__name__}: {str(err)[:160]}); pass the recipe (--recipe FILE)"
            ) from None
        stored = None
    if recipe is None:
        if stored is None:
            raise FileNotFoundError(f"no recipe for {target.name}: {state} is missing; pass the recipe (--recipe FILE)")
        return stored_recipe, False
    if stored is not None and stored.get("fingerprint") != recipe_fingerprint(recipe):
        raise DatasetError(
            f"--recipe {recipe.name!r} differs from the recipe the dataset was made with "
            f"({state}); rebuild without --recipe"
        )
    return recipe, True


def rebuild_record(recipe: Recipe, plan: ShardPlan, scan: TarScan, old: dict | None) -> dict:
    """A fresh shard record from the scan of a whole tar. Failures come from the `old` record; a planned
    key absent from the tar without a recorded failure is left out (not done: the record no longer covers
    the plan, so a run renders it)."""
    planned = plan_keys(plan)
    keys = [k for k in planned if k in scan.members]
    old_failures = {f.get("key"): f for f in (old or {}).get("failures", []) if isinstance(f, dict)}
    failures = [old_failures[k] for k in planned if k not in scan.members and k in old_failures]
    dropped = {d for k in keys for d in scan.metas.get(k, {}).get("scene", {}).get("dropped", [])}
    name = f"{plan.name}.tar"
    return {
        "name": name,
        "path": f"shards/{name}",
        "count": len(keys),
        "sha256": scan.sha256,
        "bytes": scan.size,
        "keys": keys,
        "failures": failures,
        "dropped": sorted(dropped),
        "sample_sha256": {k: scan.digests[k] for k in keys},
    }


def mark_changed(scan: TarScan, old: dict | None) -> None:
    """Mark damaged the samples whose digest differs from the one recorded when the shard was written:
    changed bytes that still decode (an uncompressed EXR, an edited meta.json) must not be blessed."""
    known = old.get("sample_sha256", {}) if isinstance(old, dict) else {}
    for key, digest in scan.digests.items():
        if key in known and known[key] != digest:
            scan.damaged.setdefault(key, "content differs from the digest recorded when the shard was written")


def _listed_digests(target: Target) -> dict[str, str]:
    """The sha256 the old manifest.json gave each shard (empty when it is missing or unreadable)."""
    try:
        manifest = parse_manifest(target.read_bytes("manifest.json"), target.location("manifest.json"))
    except (OSError, DatasetError):
        return {}
    return {s["name"]: s["sha256"] for s in manifest["shards"] if isinstance(s.get("sha256"), str)}


def mark_unlisted(scan: TarScan, listed: str | None) -> bool:
    """A shard without its record: when the old manifest's sha256 of it survives and differs, nothing can
    name the changed sample, so every sample is damaged (the tar is quarantined, never re-signed).
    Returns whether a manifest digest was there to judge by."""
    if listed is None:
        return False
    if listed != scan.sha256:
        for key in scan.members:
            scan.damaged.setdefault(
                key, "the shard's bytes differ from the sha256 in manifest.json and no shard record names the sample"
            )
    return True


def judge_derived(recipe: Recipe, unsigned: list[tuple[ShardPlan, TarScan]]) -> list[str]:
    """Where no digest survives (no shard record, no manifest entry), each sample's meta.json against the
    recipe's own description of that sample: K, camera pose, render seed (sampled again, no render).
    Marks each disagreeing sample damaged, like judge_scans."""
    problems, builds = [], {}
    for plan, scan in unsigned:
        for key, index in zip(plan_keys(plan), plan.indices, strict=True):
            meta = scan.metas.get(key)
            if meta is None or key in scan.damaged:
                continue
            scene_index, view_index = divmod(index, recipe.views_per_scene)
            if scene_index not in builds:
                builds = {scene_index: sample_scene(recipe, scene_index, NamingStore())}  # views are consecutive
            found = derived_disagreements(meta, describe(recipe, builds[scene_index], view_index))
            if found:
                problems += [f"{plan.name}.tar/{key}: {p}" for p in found]
                scan.damaged[key] = "; ".join(found)
    return problems


def derived_disagreements(meta: dict, desc) -> list[str]:
    """meta.json's K, cam_to_world and render_seed against the description `desc` sampled from the recipe
    (a field meta.json lacks is not judged here: the readers that need it say so)."""
    wanted = {"K": desc.camera.K, "cam_to_world": desc.camera.cam_to_world, "render_seed": desc.render.seed}
    found = []
    for name, value in wanted.items():
        if name not in meta:
            continue
        stored = meta[name]
        try:
            same = np.allclose(np.asarray(stored, float), np.asarray(value, float), rtol=1e-6, atol=1e-9)
        except (TypeError, ValueError):
            same = False
        if not same:
            found.append(f"meta.json {name} is {str(stored)[:80]}, the recipe gives {str(value)[:80]}")
    return found


def judge_scans(recipe: Recipe, plans: list[ShardPlan], scans: dict, expected: set[str], tars: list[str]) -> list[str]:
    """Where the scanned tars disagree with `recipe`: tars and keys outside its plan, samples whose
    meta.json has another key, index, seed or size, whole samples without the recipe's members.
    Marks each disagreeing sample damaged in its scan (a stored recipe: they are re-rendered)."""
    planned = {f"{p.name}.tar" for p in plans}
    problems = [
        f"shards/{t} is not in the recipe's plan ({len(plans)} shards for {recipe.samples} samples, "
        f"{recipe.samples_per_shard} per shard)"
        for t in tars
        if t not in planned
    ]
    for plan in plans:
        scan = scans.get(plan.name)
        if scan is None:
            continue
        index_of = dict(zip(plan_keys(plan), plan.indices, strict=True))
        for key, names in scan.members.items():
            where = f"{plan.name}.tar/{key}"
            if key not in index_of:
                problems.append(f"{where}: key not planned in this shard by the recipe")
                scan.damaged.setdefault(key, "key not planned in this shard")
                continue
            found = meta_disagreements(scan.metas.get(key, {}), recipe, key, index_of[key])
            if key not in scan.damaged and not expected <= names and key != scan.cut:
                found.append(f"members {sorted(names)} lack the recipe's {sorted(expected - names)}")
            problems += [f"{where}: {p}" for p in found]
            if found and key not in scan.damaged:
                scan.damaged[key] = "; ".join(found)
    return problems


def meta_disagreements(meta: dict, recipe: Recipe, key: str, index: int) -> list[str]:
    """Fields of a sample's meta.json that contradict `recipe` for the planned sample (key, index)."""
    scene, view = divmod(index, recipe.views_per_scene)
    wanted = {
        "key": key,
        "index": index,
        "scene_index": scene,
        "view_index": view,
        "seed": recipe.seed,
        "width": recipe.render.width,
        "height": recipe.render.height,
    }
    return [
        f"meta.json {name} is {meta[name]!r}, the recipe gives {value!r}"
        for name, value in wanted.items()
        if name in meta and meta[name] != value
    ]


def _disagreement(recipe: Recipe, problems: list[str]) -> str:
    more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
    return (
        f"the recipe {recipe.name!r} does not match the data: {'; '.join(problems[:3])}{more}; "
        "nothing was rewritten - pass the recipe the dataset was rendered with"
    )
