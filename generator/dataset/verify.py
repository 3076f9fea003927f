"""`opacify verify`: every shard of a dataset (folder or URL) re-checked against its manifest entry:
sha256, readable to its end, safe entries, the listed keys, every sample's members present and decoding."""

from __future__ import annotations

from pathlib import Path

from generator.dataset.manifest import member_cap_of, read_manifest
from generator.dataset.shards import scan_tar
from generator.dataset.target import Target


def verify(out: str | Path | Target) -> list[str]:
    """Every problem found re-checking the shards against the manifest (empty list = good). A URL's
    shards are downloaded one at a time to a temporary file and checked there."""
    target = Target.of(out)
    manifest = read_manifest(target)
    expected, problems, cap = set(manifest["members"]), [], member_cap_of(manifest)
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
