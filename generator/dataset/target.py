"""Where a dataset lives: one `Target` for a local folder and for an fsspec URL (s3://, gs://,
file://, memory://, ...); every storage operation reads and writes through it.

A local folder (a path) is a LocalFileSystem target whose run stages in the folder itself: nothing
is copied or published. A URL is written through a local staging folder: `opacify run R --out URL`
renders into it exactly as into a local dataset (staged samples, shard tars, resume state;
`--staging DIR`, default a cache folder named after the URL), and each worker publishes every
shard it finished: the assets its samples use, the tar, then the shard's record. The record marks
the shard as done, so a run resumes from the target's records even when the staging folder is
lost. A file never appears under its final name unless whole: on filesystems with a rename it is
uploaded under a temporary name and moved; object stores (no rename) show an object only once its
upload completed, so it goes straight to its final name. Both are checked by size after the upload.

    URL/shards/*.tar, URL/manifest.json, URL/meshes/, URL/environments/, URL/textures/   what readers need
    URL/.opacify/recipe.json, URL/.opacify/shards/*.json                 what a resume needs

Every reader takes a folder or a URL alike: manifest.json through `read_bytes`, a shard tar streamed
through `open` (fsspec's file object, read ahead in blocks: never the whole dataset, nor a whole shard
first), the asset files samples name through `assets` (downloaded on first use). `opacify add` on a
URL stages and publishes like a run (generator.run.add).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import posixpath
import re
import tempfile
import uuid
from pathlib import Path

from generator.dataset import layout, lock
from generator.dataset.layout import ASSET_DIRS, DATASET_ENTRIES, QUARANTINE, STATE
from generator.dataset.plan import ShardPlan, record_if_planned
from generator.dataset.shards import entries_problem
from generator.storage import StorageError, asset_path

URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+://")  # two letters at least: C:\ is a path
OBJECT_STORES = {"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl", "oci", "oss"}


def _parse_record(data: bytes) -> dict | None:
    """A shard record's content, or None when it is not one (damaged: the run packs its tar again)."""
    try:
        record = json.loads(data)
    except ValueError:
        return None
    fields = {"name": str, "path": str, "sha256": str, "bytes": int, "keys": list, "failures": list}
    if not isinstance(record, dict) or any(not isinstance(record.get(f), t) for f, t in fields.items()):
        return None
    if any(not isinstance(f, dict) or not isinstance(f.get("key"), str) for f in record["failures"]):
        return None
    return record


def is_url(out) -> bool:
    return isinstance(out, str) and bool(URL.match(out))


def default_staging(url: str) -> Path:
    """The local staging folder of a target URL: the same one on every re-run, so it resumes."""
    url = url.rstrip("/")
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", url.split("://", 1)[1]).strip("_")[-48:]
    return cache / "opacify" / "staging" / f"{slug}-{hashlib.sha256(url.encode()).hexdigest()[:12]}"


class Target:
    """A dataset folder: `out` a local path (`folder` is set: the dataset is its own staging) or an fsspec
    URL (`folder` None). `rel` paths are dataset-relative ("shards/x.tar"); `name` is how messages say it."""

    def __init__(self, out: str | Path):
        from fsspec.implementations.memory import MemoryFileSystem  # noqa: PLC0415 - fsspec loads with the first Target, not with every module importing this one

        fsspec = _fsspec()

        if is_url(out):
            self.url = out.rstrip("/")
            self.fs, self.root = fsspec.core.url_to_fs(self.url)
            self.folder, self.name = None, self.url
        else:
            self.folder, self.name = Path(out), str(Path(out))
            self.fs, self.root = fsspec.filesystem("file"), os.path.abspath(self.folder)
            self.url = f"file://{self.root}"
        protocols = {self.fs.protocol} if isinstance(self.fs.protocol, str) else set(self.fs.protocol)
        self.direct = bool(protocols & OBJECT_STORES)
        self.in_process = isinstance(self.fs, MemoryFileSystem)  # other processes see another memory://
        self._assets: set[str] = set()  # content-named assets known to be there

    @classmethod
    def of(cls, out: str | Path | Target) -> Target:
        return out if isinstance(out, Target) else cls(out)

    def __str__(self) -> str:
        return self.name  # messages name the folder or the URL as the user gave it

    @property
    def local(self) -> bool:
        """A local folder given as a path: a run writes it in place (no staging copy, nothing published)."""
        return self.folder is not None

    def path(self, rel: str) -> str:
        return posixpath.join(self.root, rel)

    def location(self, rel: str) -> str:
        """How `rel` is named to users and to `open_location`: a local path, else the URL."""
        return str(self.folder / rel) if self.local else f"{self.url}/{rel}"

    @property
    def source(self) -> str:
        """The dataset as exports and reports record it: the resolved folder, else the URL."""
        return str(self.folder.resolve()) if self.local else self.url

    @property
    def on_disk(self) -> Path | None:
        """The dataset's folder on this machine (a path, or a file:// URL), None for a remote target."""
        from fsspec.implementations.local import LocalFileSystem  # noqa: PLC0415 - fsspec loads with the first Target, not with every module importing this one

        return Path(self.root) if isinstance(self.fs, LocalFileSystem) else None

    # -- reading --------------------------------------------------------------------------------
    def exists(self, rel: str) -> bool:
        return self.fs.exists(self.path(rel))

    def read_bytes(self, rel: str) -> bytes:
        return self.fs.cat_file(self.path(rel))

    def open(self, rel: str):
        """`rel` opened for reading (a binary file object): streamed through fsspec from a URL, read
        ahead in blocks, never downloaded whole first. FileNotFoundError when it is missing."""
        if self.local:
            return open(self.folder / rel, "rb")
        return self.fs.open(self.path(rel), "rb")

    def sha256(self, rel: str) -> str:
        """SHA-256 of `rel`, streamed (a shard is not held in memory, nor downloaded to a file)."""
        h = hashlib.sha256()
        with self.open(rel) as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        return h.hexdigest()

    def read_json(self, rel: str) -> dict | None:
        try:
            return json.loads(self.read_bytes(rel))
        except FileNotFoundError:
            return None

    def read_record(self, shard_name: str) -> dict | None:
        """The finished-shard record of `shard_name`; a damaged one (not JSON, not a record) reads as missing:
        a run packs its tar again, a rebuild writes it anew."""
        try:
            return _parse_record(self.read_bytes(layout.record_rel(shard_name)))
        except (FileNotFoundError, IsADirectoryError):
            return None

    def names(self, rel: str) -> list[str]:
        """The file names in folder `rel` (none when it is missing)."""
        try:
            return sorted(posixpath.basename(p.rstrip("/")) for p in self.fs.ls(self.path(rel), detail=False))
        except FileNotFoundError:
            return []

    def tree_bytes(self, rel: str) -> int:
        return self.fs.du(self.path(rel)) if self.exists(rel) else 0

    @contextlib.contextmanager
    def local_copy(self, rel: str):
        """`rel` as a local file for the block (None when it is missing): the file itself in a local
        folder, else downloaded to a temporary file (one at a time: shards may be large)."""
        if self.local:
            path = self.folder / rel
            yield path if path.is_file() else None
            return
        with tempfile.TemporaryDirectory(prefix="opacify-") as tmp:
            local = Path(tmp) / posixpath.basename(rel)
            try:
                self.get(rel, local)
            except FileNotFoundError:
                local = None
            yield local

    def get(self, rel: str, local: Path) -> None:
        """Download `rel` to `local` (temporary name, then renamed: never a partial local file)."""
        local.parent.mkdir(parents=True, exist_ok=True)
        tmp = local.with_name(f".{local.name}.fetch")
        try:
            self.fs.get_file(self.path(rel), str(tmp))
            os.replace(tmp, local)
        finally:
            tmp.unlink(missing_ok=True)

    @contextlib.contextmanager
    def assets(self):
        """The dataset's asset files (meshes/, environments/, textures/) as local files for the block:
        `Assets.path(rel)` is the file in a local folder, and for a URL a download made on first use
        into a temporary folder (each file once; removed with the block)."""
        if self.local:
            yield Assets(self, self.folder)
            return
        with tempfile.TemporaryDirectory(prefix="opacify-assets-") as tmp:
            yield Assets(self, Path(tmp))

    def fetch_assets(self, root: Path, samples: list[dict]) -> None:
        """The assets the samples' meta.json name, downloaded into the staging folder `root` where it lacks
        them (a writer that extends a URL dataset renders from the staging copy); a local folder has them."""
        if self.local:
            return
        for rel in sorted(_asset_paths(samples)):
            Assets(self, Path(root)).path(rel)

    # -- writing --------------------------------------------------------------------------------
    def write_json(self, rel: str, data) -> None:
        """`rel` := `data` as JSON, atomically."""
        if self.local:
            layout.write_json_atomic(self.folder / rel, data)
            return
        with tempfile.TemporaryDirectory(prefix="opacify-") as tmp:
            local = Path(tmp) / posixpath.basename(rel)
            local.write_text(json.dumps(data, indent=1))
            self.put(local, rel)

    def put(self, local: Path, rel: str) -> None:
        """Upload a local file to `rel`: whole under its final name, or not there at all. Temporary
        names are unique: concurrent jobs (a SLURM array) may upload manifest.json at the same time."""
        tmp_name = f".{posixpath.basename(rel)}.{uuid.uuid4().hex[:8]}.tmp"
        tmp_rel = rel if self.direct else posixpath.join(posixpath.dirname(rel), tmp_name)
        tmp, size = self.path(tmp_rel), Path(local).stat().st_size
        try:
            if not self.direct:  # object stores have no folders (and makedirs may try to create the bucket)
                self.fs.makedirs(posixpath.dirname(tmp), exist_ok=True)
            self.fs.put_file(str(local), tmp)
            arrived = self.fs.size(tmp)
            if arrived != size:
                raise OSError(errno.EIO, f"upload incomplete: {arrived} of {size} bytes arrived")
            if tmp_rel != rel:
                self.fs.mv(tmp, self.path(rel))
        except OSError as err:
            self._discard(tmp)
            raise StorageError(self.location(tmp_rel), f"could not publish {rel}", err) from err

    def publish(self, staging: Path, rel: str) -> None:
        """The staging folder's `rel` to the target (a local folder is its own staging: nothing to do)."""
        if not self.local:
            self.put(Path(staging) / rel, rel)

    def remove(self, rel: str) -> None:
        if self.exists(rel):
            self.fs.rm(self.path(rel), recursive=True)

    def _discard(self, path: str) -> None:
        try:
            self.fs.rm(path)
        except OSError:  # never written, or the target refuses even that: the error above says why
            pass

    def quarantine(self, rel: str) -> str:
        """Move a damaged tar to .opacify/quarantine/ (kept as evidence, never blessed); returns where to."""
        stem = posixpath.basename(rel).removesuffix(".tar")
        dest, n = f"{QUARANTINE}/{stem}.tar", 1
        while self.exists(dest):
            dest, n = f"{QUARANTINE}/{stem}.{n}.tar", n + 1
        try:
            if not self.direct:
                self.fs.makedirs(posixpath.dirname(self.path(dest)), exist_ok=True)
            self.fs.mv(self.path(rel), self.path(dest))
        except OSError as err:
            raise StorageError(self.location(rel), "could not move a damaged shard to quarantine", err) from err
        return dest

    def clear(self) -> None:
        """--overwrite: remove the dataset; of .opacify/ it keeps the lock files this run holds
        (generator.dataset.lock)."""
        for rel in DATASET_ENTRIES:
            if rel != STATE:
                self.remove(rel)
                continue
            for name in self.names(STATE):
                if not name.startswith(lock.LOCK):
                    self.remove(f"{STATE}/{name}")

    # -- writers --------------------------------------------------------------------------------
    def writer_lock(self, command: str):
        """The writer lock of an existing local dataset folder (generator.dataset.lock.DatasetLock);
        object stores have no locks (docs/scaling.md): a URL's is a no-op."""
        if not self.local:
            return contextlib.nullcontext()
        if not self.folder.is_dir():
            raise FileNotFoundError(f"no dataset at {self.name}: not a folder")
        return lock.DatasetLock(self.folder, command)

    def writer(self, manifest: dict) -> dict | None:
        """The run or `add` writing the dataset now (its lock holder), None when none is. A URL has no lock
        to ask: there the manifest's own `writing` mark is all there is."""
        if self.local:
            return lock.writer(self.folder)
        return (manifest.get("writer") or {}) if manifest.get("writing") else None

    # -- shards ---------------------------------------------------------------------------------
    def records(self, plans: list[ShardPlan], cap: int | None = None) -> list[dict | None]:
        """The record of each planned shard finished here, else None. Finished: the record parses and
        covers its plan, and its tar is there with the size the record gives (a cut or grown tar is not:
        the run packs it again from what reads whole); in a local folder a tar modified after its record
        was written is also hashed against the record's sha256, and with `cap` (the member cap: a run's
        start) its entries are checked from their headers (a re-signed tar with a link or an oversize
        member). Cheap: sizes first, digests only of what changed since."""
        self.fs.invalidate_cache(self.path("shards"))  # workers in other processes uploaded meanwhile
        sizes = self._sizes("shards")
        wanted = [self.path(layout.record_rel(p.name)) for p in plans if f"{p.name}.tar" in sizes]
        raw = self.fs.cat(wanted, on_error="omit") if wanted else {}
        found = {posixpath.basename(k).removesuffix(".json"): _parse_record(v) for k, v in raw.items()}
        return [self._finished(found.get(p.name), p, sizes.get(f"{p.name}.tar"), cap) for p in plans]

    def _sizes(self, rel: str) -> dict[str, int]:
        try:
            entries = self.fs.ls(self.path(rel), detail=True)
        except FileNotFoundError:
            return {}
        return {posixpath.basename(e["name"].rstrip("/")): e.get("size") for e in entries if e.get("type") == "file"}

    def _finished(self, record: dict | None, plan: ShardPlan, size: int | None, cap: int | None) -> dict | None:
        if record is None or size is None or record_if_planned(record, plan) is None or record["bytes"] != size:
            return None
        if self.local:
            tar, rec = self.folder / "shards" / f"{plan.name}.tar", self.folder / layout.record_rel(plan.name)
            if tar.stat().st_mtime_ns > rec.stat().st_mtime_ns and layout.sha256_file(tar) != record["sha256"]:
                return None
            if cap is not None and entries_problem(tar, cap, record["keys"]) is not None:
                return None
        return record

    def fetch_shard(self, root: Path, plan: ShardPlan) -> None:
        """A tar of this shard at the target that is not recorded as done (a grown dataset, a run killed
        between tar and record): fetched into the staging so its samples are reused, not re-rendered."""
        local = Path(root) / "shards" / f"{plan.name}.tar"
        if not local.exists() and self.exists(f"shards/{plan.name}.tar"):
            self.get(f"shards/{plan.name}.tar", local)

    def publish_shard(self, root: Path, record: dict, samples: list[dict]) -> None:
        """Assets first, then the tar, then its record (which marks the shard done); then the local tar
        is dropped (the staging folder only keeps what is not at the target yet). A local folder is its
        own staging: nothing to do."""
        if self.local:
            return
        for rel in sorted(_asset_paths(samples)):
            self._publish_asset(Path(root), rel)
        name = record["name"].removesuffix(".tar")
        self.put(Path(root) / record["path"], record["path"])
        self.put(Path(root) / layout.record_rel(name), layout.record_rel(name))
        (Path(root) / record["path"]).unlink()

    def _publish_asset(self, root: Path, rel: str) -> None:
        if rel in self._assets or not (root / rel).is_file():  # not local: restaged from the target's tar
            return
        if not self.exists(rel):  # content-named: same name, same bytes
            self.put(root / rel, rel)
        self._assets.add(rel)


class Assets:
    """Dataset-relative asset paths read from a dataset (meta.json) as local files under `folder`: the
    dataset's own folder, or a local copy of a URL's assets filled on demand (Target.assets)."""

    def __init__(self, target: Target, folder: Path):
        self.target, self.folder = target, Path(folder)

    def path(self, rel: str) -> Path:
        """The local file of `rel`; a path leaving the dataset is a DatasetError (storage.asset_path),
        one missing at the URL a FileNotFoundError naming it."""
        path = asset_path(self.folder, rel)
        if not self.target.local and not path.is_file():
            try:
                self.target.get(str(rel), path)
            except FileNotFoundError:
                raise FileNotFoundError(f"{self.target.location(str(rel))} is missing (named by a sample)") from None
        return path


def open_location(location: str):
    """A file named by `Target.location` (a local path or an fsspec URL, e.g. a shard's `__url__`), opened
    for reading: a URL is streamed through fsspec."""
    if not is_url(location):
        return open(location, "rb")
    fs, path = _fsspec().core.url_to_fs(location)
    return fs.open(path, "rb")


_FORK_SAFE: list[bool] = []


def _fsspec():
    """fsspec, made safe for readers in forked processes (torch DataLoader workers): its async filesystems
    (s3fs, gcsfs, http) run on one IO thread per process that a fork does not copy, so a child would wait
    on the parent's forever; after a fork the child starts its own (fsspec.asyn.reset_lock)."""
    import fsspec  # noqa: PLC0415 - fsspec loads with the first Target, not with every module importing this one
    from fsspec import asyn  # noqa: PLC0415 - fsspec loads with the first Target, not with every module importing this one

    if not _FORK_SAFE:
        os.register_at_fork(after_in_child=asyn.reset_lock)
        _FORK_SAFE.append(True)
    return fsspec


def _asset_paths(samples: list[dict]) -> set[str]:
    """Dataset-relative asset files (meshes/, environments/, textures/) named anywhere in the samples' meta.json."""
    found: set[str] = set()

    def walk(value) -> None:
        if isinstance(value, dict):
            value = list(value.values())
        if isinstance(value, list):
            for v in value:
                walk(v)
        elif isinstance(value, str) and value.startswith(tuple(f"{d}/" for d in ASSET_DIRS)):
            found.add(value)

    for sample in samples:
        if "meta.json" in sample:
            walk(json.loads(sample["meta.json"]))
    return found
