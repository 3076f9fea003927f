"""Shard tars: writing one from its staged samples, reading and scanning one (whole, cut or hostile),
per-sample digests, and in-memory tars. A tar is written under a temporary name and renamed whole."""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path

import webdataset as wds

from generator.dataset import integrity, layout
from generator.dataset.plan import ShardPlan
from generator.storage import DatasetError, StorageError

TAR_MTIME = 0  # reproducible tar files


class CorruptShardError(RuntimeError):
    """A shard could not be read whole (truncated, bit-flipped, missing) while streaming."""


def write_shard(root: Path, plan: ShardPlan, samples: list[dict], failures: list[dict]) -> dict:
    """Tar the staged samples (temp name, then rename) and record the shard. Returns the record."""
    shard_dir = Path(root) / "shards"
    shard_dir.mkdir(parents=True, exist_ok=True)
    final = shard_dir / f"{plan.name}.tar"
    tmp = shard_dir / f".{plan.name}.tar.tmp"
    writer = None
    try:
        with open(tmp, "wb") as stream:
            writer = wds.TarWriter(stream, encoder=False, mtime=TAR_MTIME)
            for sample in samples:
                writer.write(sample)
            writer.close()
            stream.flush()
            os.fsync(stream.fileno())  # network filesystems report a full disk here, not at write()
    except OSError as err:
        if writer is not None:  # drop the half-written tar stream without flushing it into a closed file
            for obj in (writer.tarstream, getattr(writer.tarstream, "fileobj", None)):
                if obj is not None:
                    obj.closed = True
        tmp.unlink(missing_ok=True)  # never leave a partial shard behind, under any name
        raise StorageError(tmp, f"could not write shard {plan.name}", err) from err
    digest = layout.sha256_file(tmp)
    os.replace(tmp, final)
    dropped = sorted(
        {d for s in samples if "meta.json" in s for d in json.loads(s["meta.json"]).get("scene", {}).get("dropped", [])}
    )
    record = {
        "name": final.name,
        "path": f"shards/{final.name}",
        "count": len(samples),
        "sha256": digest,
        "bytes": final.stat().st_size,
        "keys": [s["__key__"] for s in samples],
        "failures": failures,
        "dropped": dropped,
        "sample_sha256": {s["__key__"]: sample_digest(s) for s in samples},
    }
    record_path = Path(root) / layout.record_rel(plan.name)
    try:
        layout.write_json_atomic(record_path, record)
    except OSError as err:  # the tar is whole; without its record a re-run re-tars it from itself
        raise StorageError(record_path, f"could not record shard {plan.name}", err) from err
    return record


def sample_digest(sample: dict) -> str:
    """SHA-256 (16 hex digits) over one sample's member names and bytes: names the corrupted sample."""
    h = hashlib.sha256()
    for name in sorted(k for k in sample if not k.startswith("__")):
        h.update(name.encode() + b"\0" + hashlib.sha256(sample[name]).digest())
    return h.hexdigest()[:16]


def tar_bytes(samples: list[dict]) -> bytes:
    """An in-memory WebDataset tar (tests, exports)."""
    stream = io.BytesIO()
    writer = wds.TarWriter(stream, encoder=False, mtime=TAR_MTIME)
    for s in samples:
        writer.write(s)
    writer.close()
    return stream.getvalue()


def read_tar_samples(path: Path, cap: int | None = None) -> list[dict]:
    """All samples of one shard tar in order, members as bytes plus "__key__" (webdataset's grouping).
    DatasetError for an entry that is not a sample member (integrity.entry_problem: e.g. /abs/path/EVIL,
    a link, a member over `cap` bytes), CorruptShardError for a tar that does not read whole."""
    samples: dict[str, dict] = {}
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                problem = integrity.entry_problem(info, cap)
                if problem:
                    raise DatasetError(f"{path}: {problem}")
                key, _, member = info.name.partition(".")
                data = tar.extractfile(info).read()
                if len(data) != info.size:
                    raise EOFError(f"member {info.name} truncated")
                samples.setdefault(key, {"__key__": key})[member] = data
    except (tarfile.TarError, EOFError) as err:
        raise CorruptShardError(
            f"{path}: damaged shard ({type(err).__name__}: {err}); see opacify verify / --rebuild-manifest"
        ) from err
    return list(samples.values())


def check_entries(path: Path, cap: int | None = None) -> None:
    """Refuse (DatasetError) a shard tar holding any entry that is not a sample member
    (integrity.entry_problem), from its headers alone: what readers run before streaming one."""
    problem = entries_problem(path, cap)
    if problem:
        raise DatasetError(f"{path}: {problem}; see opacify verify")


def entries_problem(path: Path, cap: int | None = None, keys: list[str] | None = None) -> str | None:
    """What is wrong with a shard tar's entries, from the headers alone: the first one that is not a
    sample member, or (given the `keys` its record lists) other keys than those. None: nothing; a tar
    that does not read is judged only when `keys` are given (readers: the stream says so)."""
    seen = set()
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                problem = integrity.entry_problem(info, cap)
                if problem:
                    return problem
                seen.add(info.name.partition(".")[0])
    except (tarfile.TarError, EOFError, OSError) as err:
        return None if keys is None else f"unreadable ({type(err).__name__}: {err})"
    if keys is not None and seen != set(keys):
        return f"holds keys {sorted(seen)[:3]}..., its record lists {sorted(keys)[:3]}..."
    return None


def whole_tar_samples(path: Path, expected: set[str] | None = None, cap: int | None = None):
    """The samples of a shard tar that read whole and decode (members as bytes plus "__key__"), one at a
    time, skipping damaged ones and unsafe entries, stopping quietly where the tar is cut. The sample
    the tar broke in counts as damaged unless it has every `expected` member."""
    seen: set[str] = set()
    for group in _tar_groups(path, TarScan(), cap):
        if group.key in seen or (group.cut and expected is None):
            continue
        seen.add(group.key)
        if not integrity.sample_problems(group.members, expected):
            yield {"__key__": group.key, **group.members}


@dataclass
class TarScan:
    """What reading one shard tar to its end found."""

    members: dict[str, set[str]] = field(default_factory=dict)  # member names per key, in tar order
    digests: dict[str, str] = field(default_factory=dict)  # sample_digest per key
    error: str | None = None  # why the tar does not read to its end
    unsafe: list[str] = field(default_factory=list)  # why entries are not sample members (entry_problem)
    damaged: dict[str, str] = field(default_factory=dict)  # key -> why it does not decode (decode=True)
    metas: dict[str, dict] = field(default_factory=dict)  # parsed meta.json per key (decode=True)
    cut: str | None = None  # the key being read where the tar broke
    sha256: str | None = None  # of the whole file (scan_tar)
    size: int | None = None

    @property
    def whole(self) -> bool:
        """Reads to its end, every entry a sample member, every sample decodes: a rebuild may bless it."""
        return not (self.error or self.damaged or self.unsafe)


@dataclass
class _Group:
    key: str
    members: dict[str, bytes]
    cut: bool = False  # the tar broke while (or right after) reading this sample


def scan_tar(path: Path, decode: bool = False, cap: int | None = None) -> TarScan:
    """Members per key, per-sample digests, the read error (None if the tar reads to its end) and the
    file's sha256 and size; with `decode`, also every member decoded (integrity.sample_problems).
    One sample in memory at a time; an entry over `cap` bytes is not read (scan.unsafe)."""
    scan = TarScan()
    try:
        scan.sha256, scan.size = layout.sha256_file(path), Path(path).stat().st_size
    except OSError:  # unreadable: _tar_groups says why in scan.error
        pass
    for group in _tar_groups(path, scan, cap):
        if group.key in scan.members:  # webdataset would yield it twice, half each time
            scan.members[group.key] |= set(group.members)
            scan.damaged[group.key] = "its entries are not consecutive in the tar"
            continue
        scan.members[group.key] = set(group.members)
        scan.digests[group.key] = sample_digest(group.members)
        if group.cut:
            scan.cut = group.key
        if decode:
            problems = integrity.sample_problems(group.members)
            if problems:
                scan.damaged[group.key] = "; ".join(problems)
            elif "meta.json" in group.members:
                meta = integrity.strict_json(group.members["meta.json"])
                scan.metas[group.key] = meta if isinstance(meta, dict) else {}
    return scan


def _tar_groups(path: Path, scan: TarScan, cap: int | None = None):
    """The tar's consecutive entries of one key as one sample; sets scan.error and scan.unsafe."""
    current = None
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                problem = integrity.entry_problem(info, cap)
                if problem:
                    scan.unsafe.append(problem)
                    continue
                key, _, member = info.name.partition(".")
                payload = tar.extractfile(info).read()  # read through: detects truncation
                if len(payload) != info.size:
                    raise EOFError(f"member {info.name} truncated")
                if current is not None and current.key != key:
                    yield current
                    current = None
                current = current or _Group(key, {})
                current.members[member] = payload
            end = tar.offset
        with open(path, "rb") as f:  # tarfile stops silently at a cut header: check the end marker
            f.seek(end)
            tail = f.read(1024)
        if len(tail) < 1024 or tail.strip(b"\0"):
            scan.error = "truncated: no end-of-archive marker after the last member"
    except (tarfile.TarError, OSError, EOFError) as err:
        scan.error = f"{type(err).__name__}: {err}"
    if current is not None:
        current.cut = scan.error is not None
        yield current
