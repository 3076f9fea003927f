"""`read_samples`: stream a dataset's samples (raw member bytes) with webdataset, refusing or skipping
what is damaged or hostile: cut or changed shards, unsafe keys, incomplete samples."""

from __future__ import annotations

import warnings
from pathlib import Path

import webdataset as wds

from generator.dataset import integrity
from generator.dataset.layout import sha256_file
from generator.dataset.manifest import member_cap_of, read_manifest
from generator.dataset.shards import CorruptShardError, check_entries
from generator.storage import DatasetError


def read_samples(root: Path, on_error: str = "raise", check_sha256: bool = False):
    """Iterate all samples of a dataset with the webdataset library (dicts of raw bytes).

    on_error="raise" (default) fails loudly on a damaged shard (webdataset's reraise_exception) with
    CorruptShardError naming it; "skip" warns and goes on (warn_and_continue), yielding only whole
    samples. check_sha256=True also hashes each shard against the manifest before streaming it
    (a second read; catches bit flips inside payloads, which tar headers do not) and raises / skips
    the whole shard on a mismatch."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    manifest = read_manifest(root)
    expected = set(manifest["members"])
    shards = []
    for s in manifest["shards"]:
        path = Path(root) / s["path"]
        if check_sha256 and (not path.is_file() or sha256_file(path) != s["sha256"]):
            message = f"{s['name']}: {'missing' if not path.is_file() else 'sha256 mismatch'} ({path})"
            if on_error == "raise":
                raise CorruptShardError(message)
            warnings.warn(f"skipping shard {message}", stacklevel=2)
            continue
        shards.append(s)
    urls = [str(Path(root) / s["path"]) for s in shards]
    listed = {
        url: set(s["keys"]) for url, s in zip(urls, shards, strict=True)
    }  # only what the manifest lists, not members a tar gained after its manifest entry
    handler = wds.reraise_exception if on_error == "raise" else wds.warn_and_continue
    stream = wds.WebDataset(
        urls,
        shardshuffle=False,
        handler=handler,
        empty_check=False,
        workersplitter=member_files_only(member_cap_of(manifest), on_error),
    )

    def samples():
        iterator, url = iter(stream), None
        while True:
            try:
                sample = next(iterator)
            except StopIteration:
                return
            except Exception as err:  # noqa: BLE001 - only reached with on_error="raise"
                raise CorruptShardError(
                    f"damaged shard while streaming {root} (after {url or 'the start'}): {type(err).__name__}: {err}"
                ) from err
            url = sample.get("__url__", url)
            problem = _streamed_problem(sample, expected)
            if problem:
                message = f"{Path(str(url)).name}: {problem}"
                if on_error == "raise":
                    raise CorruptShardError(message)
                warnings.warn(f"skipping {message}", stacklevel=2)
                continue
            if sample.get("__key__") not in listed.get(url, ()):  # a run rewrote the tar after the manifest
                continue
            yield sample

    return samples()


def member_files_only(cap: int, on_error: str = "raise", split=wds.split_by_worker):
    """A webdataset shard-list stage (its `workersplitter`): the worker's shards, each refused before it
    is opened when any tar entry is not a sample member (a link, a directory, a device, a foreign name,
    a member over `cap` bytes: integrity.entry_problem). webdataset itself skips such entries quietly.
    With on_error="skip" a refused shard is skipped with a warning."""

    def stage(shards):
        for shard in split(shards):
            try:
                check_entries(shard["url"], cap)
            except DatasetError as err:
                if on_error == "raise":
                    raise
                warnings.warn(f"skipping shard {err}", stacklevel=2)
                continue
            yield shard

    return stage


def _streamed_problem(sample: dict, expected: set[str]) -> str | None:
    """Why read_samples must not yield `sample`: a key that is not a sample key (a hostile tar naming
    /abs/path/EVIL), or missing members (extra ones are fine: added by exporters / tools)."""
    key = sample.get("__key__")
    if not integrity.is_key(key):
        return f"sample key {str(key)[:120]!r} is not a dataset key (allowed: {integrity.KEY_RULE})"
    names = {k for k in sample if not k.startswith("__")}
    if not expected <= names:
        return f"sample {key} is incomplete (missing {sorted(expected - names)})"
    return None
