"""`opacify verify`: every shard of a dataset (folder or URL) re-checked against its manifest entry:
sha256, readable to its end, safe entries, the listed keys, every sample's members present and decoding."""

from __future__ import annotations

from pathlib import Path

from generator.dataset.manifest import member_cap_of, read_manifest
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.shards import scan_tar
from generator.dataset.target import Target
from generator.recipe import Recipe


def verify(out: str | Path | Target) -> list[str]:
    """Every problem found re-checking the manifest's own arithmetic against its plan and the shard
    records, the shards against the manifest, and the files in shards/ it does not name (empty list =
    good). A URL's shards are downloaded one at a time to a temporary file and checked there."""
    target = Target.of(out)
    manifest = read_manifest(target)
    expected, cap = set(manifest["members"]), member_cap_of(manifest)
    problems = manifest_problems(manifest, target) + unlisted_files(manifest, target, cap)
    for shard in manifest["shards"]:
        with target.local_copy(shard["path"]) as path:
            if path is None:
                problems.append(f"{shard['name']}: missing file {target.location(shard['path'])}")
                continue
            record = shard["name"].removesuffix(".tar")
            problems += verify_shard(
                shard,
                path,
                expected,
                lambda record=record: (target.read_record(record) or {}).get("sample_sha256", {}),
                cap,
            )
    return problems


def verify_shard(shard: dict, path: Path, expected: set[str], known_digests, cap: int | None = None) -> list[str]:
    """Problems of one shard file against its manifest entry; `known_digests()` gives the record's
    per-sample digests (read only when the sha256 differs, to name the changed samples). Every
    member is decoded: a sample that does not decode is named even where the sha256 matches."""
    problems = []
    scan = scan_tar(path, decode=True, cap=cap)
    sha_ok = scan.sha256 == shard["sha256"]
    if not sha_ok:
        problems.append(f"{shard['name']}: sha256 mismatch (file changed or corrupted)")
    members, digests = scan.members, scan.digests
    if scan.error is not None:
        last = list(members)[-1] if members else None
        problems.append(
            f"{shard['name']}: unreadable tar ({scan.error})"
            + (f"; last sample read: {last}" if last else "; no sample readable")
        )
    for why in scan.unsafe[:5]:
        problems.append(f"{shard['name']}: {why}; readers refuse this tar")
    if sorted(members) != sorted(shard["keys"]):
        missing = [k for k in shard["keys"] if k not in members]
        extra = sorted(set(members) - set(shard["keys"]))
        problems.append(
            f"{shard['name']}: keys differ from the manifest "
            f"({len(members)} in the tar, {shard['count']} listed)"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; not listed {', '.join(extra)}" if extra else "")
        )
    for key, names in members.items():
        if names != expected:
            problems.append(f"{shard['name']}/{key}: members {sorted(names)} != expected {sorted(expected)}")
    for key, why in scan.damaged.items():
        problems.append(f"{shard['name']}/{key}: damaged sample ({why})")
    if not sha_ok:  # name the changed sample(s) from the per-sample digests of the shard record
        known = known_digests()
        for key, digest in digests.items():
            if key in known and known[key] != digest:
                problems.append(f"{shard['name']}/{key}: sample content changed (corrupted bytes)")
    return problems


def manifest_problems(manifest: dict, target: Target) -> list[str]:
    """Where manifest.json contradicts itself, the plan of its own recipe, or the shard records: counts
    that do not add up, shards or keys the plan does not have, `complete` without every shard, an entry
    whose sha256, size or keys differ from its shard's record."""
    shards, problems = manifest["shards"], []
    for s in shards:
        if not isinstance(s.get("keys"), list) or s.get("count") != len(s["keys"]):
            problems.append(
                f"manifest.json: {s['name']} count {s.get('count')!r} != its {len(s.get('keys') or [])} keys"
            )
    total = sum(len(s.get("keys") or []) for s in shards)
    if manifest["samples"] != total:
        problems.append(f"manifest.json: samples {manifest['samples']!r} != the {total} keys its shards list")
    names = [s["name"] for s in shards]
    if len(set(names)) != len(names):
        problems.append(
            f"manifest.json: a shard is listed twice ({', '.join(sorted({n for n in names if names.count(n) > 1}))})"
        )
    try:
        recipe = Recipe.model_validate(manifest["recipe"])
    except (ValueError, TypeError) as err:
        return [*problems, f"manifest.json: its recipe does not validate ({str(err).splitlines()[0][:160]})"]
    plans = {f"{p.name}.tar": p for p in shard_plans(recipe)}
    planned = sum(len(p.indices) for p in plans.values())
    if manifest["planned_samples"] != planned:
        problems.append(
            f"manifest.json: planned_samples {manifest['planned_samples']!r} != the {planned} samples of its recipe"
        )
    failed = {f.get("key") for f in manifest["failures"] if isinstance(f, dict)}
    for s in shards:
        plan = plans.get(s["name"])
        if plan is None:
            problems.append(f"manifest.json: {s['name']} is not in its recipe's plan ({len(plans)} shards)")
            continue
        keys = plan_keys(plan)
        if list(s["keys"]) != [k for k in keys if k not in failed]:
            problems.append(f"manifest.json: {s['name']} keys differ from its plan (less the failed samples)")
        record = target.read_record(plan.name)
        if isinstance(record, dict):
            differ = [f for f in ("sha256", "bytes", "keys") if record.get(f) != s.get(f)]
            if differ:
                problems.append(f"manifest.json: {s['name']} {', '.join(differ)} differ from its record")
    if manifest["complete"] != (set(names) == set(plans)):
        missing = sorted(set(plans) - set(names))
        problems.append(
            f"manifest.json: complete is {manifest['complete']!r}, but "
            + (
                f"{len(missing)} planned shard(s) are not listed ({', '.join(missing[:3])})"
                if missing
                else "every shard is"
            )
        )
    return problems


def unlisted_files(manifest: dict, target: Target, cap: int) -> list[str]:
    """The files in shards/ that manifest.json does not name; of tars, which would yield samples twice
    to a reader that globs shards/*.tar (as stock webdataset users do). Not reported: a run's hidden
    partial shard (.<name>.tar.tmp), and in an incomplete dataset a planned shard's unfinished tar whose
    samples the manifest does not list (the next run finishes it)."""
    listed = {s["name"] for s in manifest["shards"]}
    keys = {k for s in manifest["shards"] for k in s.get("keys") or []}
    problems = []
    for name in target.names("shards"):
        if name in listed or (name.startswith(".") and name.endswith(".tar.tmp")):
            continue
        if not name.endswith(".tar"):
            problems.append(f"shards/{name}: not named by manifest.json (a stray file; delete it)")
            continue
        with target.local_copy(f"shards/{name}") as path:
            found = set(scan_tar(path, cap=cap).members) if path is not None else set()
        twice = sorted(found & keys)
        if not twice and not manifest["complete"] and _planned_shard(manifest, name):
            continue
        problems.append(
            f"shards/{name}: a tar manifest.json does not name"
            + (
                f"; a reader globbing shards/*.tar gets {len(twice)} sample(s) twice ({', '.join(twice[:3])})"
                if twice
                else ""
            )
            + "; delete it, or `opacify verify DIR --rebuild-manifest` if it belongs to the plan"
        )
    return problems


def _planned_shard(manifest: dict, name: str) -> bool:
    try:
        return name in {f"{p.name}.tar" for p in shard_plans(Recipe.model_validate(manifest["recipe"]))}
    except (ValueError, TypeError):
        return False
