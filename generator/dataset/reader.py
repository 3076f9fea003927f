"""`read_samples`: stream a dataset's samples (raw member bytes) with webdataset, refusing or skipping
what is damaged or hostile: cut or changed shards, unsafe keys, incomplete samples.

A dataset is a local folder or an fsspec URL (generator.dataset.target): `shard_stream` is the
webdataset pipeline both this reader and generator.train.loader iterate; it opens each shard through
`open_location` (a local file, or fsspec's streamed file object for a URL) instead of webdataset's
own `gopen`, so every protocol fsspec has (s3://, gs://, az://, http(s)://, file://, memory://) reads
the same way, one sequential pass per shard."""

from __future__ import annotations

import re
import tarfile
import warnings
from pathlib import Path

import webdataset as wds
from webdataset.tariterators import group_by_keys

from generator.dataset import integrity
from generator.dataset.manifest import member_cap_of, read_manifest
from generator.dataset.shards import CorruptShardError, check_entries
from generator.dataset.target import Target, is_url, open_location
from generator.storage import DatasetError

SKIP_META = re.compile(r"__[^/]*__($|/)")  # webdataset's own metadata entries (tar_file_iterator's skip_meta)


class ShardStream(wds.DataPipeline, wds.FluidInterface):
    """A webdataset pipeline (`.decode`, `.map`, `.shuffle`, ... like wds.WebDataset's) over shard tars
    opened by `open_location`."""


def shard_stream(
    locations: list[str], cap: int, on_error: str = "raise", select_files=None, split=wds.split_by_worker
) -> ShardStream:
    """Samples (raw member bytes, `__key__`, `__url__` = the shard's location) of the shard tars at
    `locations` (Target.location: local paths or URLs), in order: wds.WebDataset's stages (one node
    only, shards split over torch workers, tar entries grouped by key) with the opener and the tar
    expander of this module, which refuse entries that are not sample members (member_files_only)."""
    handler = wds.reraise_exception if on_error == "raise" else wds.warn_and_continue
    return ShardStream(
        wds.SimpleShardList(list(locations)),
        wds.single_node_only,
        member_files_only(cap, on_error, split),
        wds.pipelinefilter(open_shards)(handler=handler),
        wds.pipelinefilter(tar_members)(cap, on_error, handler=handler, select_files=select_files),
        wds.pipelinefilter(group_by_keys)(handler=handler),
    )


def open_shards(shards, handler=wds.reraise_exception):
    """dict(url=location) -> dict(url=..., stream=<open file>): local files opened, URLs streamed
    through fsspec (webdataset's url_opener, with open_location instead of gopen)."""
    for shard in shards:
        try:
            stream = open_location(shard["url"])
        except Exception as err:  # noqa: BLE001 - the handler decides: raise, or warn and go on
            if handler(err):  # (a missing local file's error names it; fsspec's name the URL)
                continue
            break
        yield (
            {**shard, "stream": stream}
            if is_url(shard["url"])
            else {**shard, "stream": stream, "local_path": shard["url"]}
        )


def tar_members(sources, cap: int, on_error: str = "raise", handler=wds.reraise_exception, select_files=None):
    """webdataset's tar_file_expander, read in one sequential pass, with every entry checked from its
    header before its bytes are read (integrity.entry_problem: a link, a foreign name, a member over
    `cap` bytes): a URL shard is checked as it streams (a local one also whole before it is opened,
    member_files_only), and such an entry ends the shard (on_error="skip": with a warning)."""
    for source in sources:
        url, stream = source["url"], source["stream"]
        where = {"__url__": url} | ({"__local_path__": source["local_path"]} if "local_path" in source else {})
        try:
            with stream, tarfile.open(fileobj=stream, mode="r|*") as tar:
                for info in tar:
                    problem = integrity.entry_problem(info, cap)
                    if problem:
                        raise DatasetError(f"{url}: {problem}; see opacify verify")
                    if SKIP_META.match(info.name) or (select_files is not None and not select_files(info.name)):
                        continue
                    yield {"fname": info.name, "data": tar.extractfile(info).read(), **where}
                    tar.members = []  # a stream: keep no TarInfo list growing with the shard
            yield {}  # the end of a shard: samples of two shards are never grouped together
        except Exception as err:  # noqa: BLE001 - the handler decides: raise, or warn and go on
            if on_error == "skip" and isinstance(err, DatasetError):
                warnings.warn(f"skipping the rest of shard {err}", stacklevel=2)
                yield {}
                continue
            if not isinstance(err, DatasetError):  # (that one names the shard already)
                err.args = (*err.args, url)
            if handler(err):
                yield {}
                continue
            break


def read_samples(root: str | Path | Target, on_error: str = "raise", check_sha256: bool = False):
    """Iterate all samples of a dataset (a folder or a URL) with the webdataset library (dicts of raw bytes).

    on_error="raise" (default) fails loudly on a damaged shard (webdataset's reraise_exception) with
    CorruptShardError naming it; "skip" warns and goes on (warn_and_continue), yielding only whole
    samples. check_sha256=True also hashes each shard against the manifest before streaming it
    (a second read; catches bit flips inside payloads, which tar headers do not) and raises / skips
    the whole shard on a mismatch."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', not {on_error!r}")
    target = Target.of(root)
    root = target.name
    manifest = read_manifest(target)
    expected = set(manifest["members"])
    shards = []
    for s in manifest["shards"]:
        problem = _sha256_problem(target, s) if check_sha256 else None
        if problem:
            message = f"{s['name']}: {problem} ({target.location(s['path'])})"
            if on_error == "raise":
                raise CorruptShardError(message)
            warnings.warn(f"skipping shard {message}", stacklevel=2)
            continue
        shards.append(s)
    urls = [target.location(s["path"]) for s in shards]
    listed = {
        url: set(s["keys"]) for url, s in zip(urls, shards, strict=True)
    }  # only what the manifest lists, not members a tar gained after its manifest entry
    stream = shard_stream(urls, member_cap_of(manifest), on_error)

    def samples():
        iterator, url = iter(stream), None
        while True:
            try:
                sample = next(iterator)
            except StopIteration:
                return
            except Exception as err:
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


def _sha256_problem(target: Target, shard: dict) -> str | None:
    """Why a shard fails check_sha256 (missing, or other bytes than the manifest's sha256), None if it passes."""
    try:
        digest = target.sha256(shard["path"])
    except (FileNotFoundError, IsADirectoryError):
        return "missing"
    return None if digest == shard["sha256"] else "sha256 mismatch"


def member_files_only(cap: int, on_error: str = "raise", split=wds.split_by_worker):
    """A webdataset shard-list stage (its `workersplitter`): the worker's shards, each local one refused
    before it is opened when any tar entry is not a sample member (a link, a directory, a device, a
    foreign name, a member over `cap` bytes: integrity.entry_problem). webdataset itself skips such
    entries quietly. A URL's shard is not read twice: tar_members checks its entries as they stream.
    With on_error="skip" a refused shard is skipped with a warning."""

    def stage(shards):
        for shard in split(shards):
            if is_url(shard["url"]):
                yield shard
                continue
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
