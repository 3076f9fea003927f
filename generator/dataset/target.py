"""Dataset output to an fsspec URL (s3://, gs://, file://, memory://, ...) through a local staging folder.

`opacify run R --out URL` renders into a local folder exactly as into a local dataset (staged
samples, shard tars, resume state; `--staging DIR`, default a cache folder named after the URL),
and each worker publishes every shard it finished: the assets its samples use, the tar, then the
shard's record. The record marks the shard as done, so a run resumes from the target's records
even when the staging folder is lost. A file never appears under its final name unless whole:
on filesystems with a rename it is uploaded under a temporary name and moved; object stores
(no rename) show an object only once its upload completed, so it goes straight to its final
name. Both are checked by size after the upload.

    URL/shards/*.tar, URL/manifest.json, URL/meshes/, URL/environments/, URL/textures/   what readers need
    URL/.opacify/recipe.json, URL/.opacify/shards/*.json                 what a resume needs
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import posixpath
import re
import tempfile
import uuid
from pathlib import Path

from generator.dataset import store as dataset
from generator.dataset.store import ASSET_DIRS, DATASET_ENTRIES, STATE, StorageError
from generator.dataset.integrity import DatasetError

URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+://")  # two letters at least: C:\ is a path
OBJECT_STORES = {"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl", "oci", "oss"}


def is_url(out) -> bool:
    return isinstance(out, str) and bool(URL.match(out))


def default_staging(url: str) -> Path:
    """The local staging folder of a target URL: the same one on every re-run, so it resumes."""
    url = url.rstrip("/")
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", url.split("://", 1)[1]).strip("_")[-48:]
    return cache / "opacify" / "staging" / f"{slug}-{hashlib.sha256(url.encode()).hexdigest()[:12]}"


class Target:
    """A dataset folder on an fsspec filesystem; `rel` paths are dataset-relative ("shards/x.tar")."""

    def __init__(self, url: str):
        import fsspec
        from fsspec.implementations.memory import MemoryFileSystem

        self.url = url.rstrip("/")
        self.fs, self.root = fsspec.core.url_to_fs(self.url)
        protocols = {self.fs.protocol} if isinstance(self.fs.protocol, str) else set(self.fs.protocol)
        self.direct = bool(protocols & OBJECT_STORES)
        self.in_process = isinstance(self.fs, MemoryFileSystem)  # other processes see another memory://
        self._assets: set[str] = set()  # content-named assets known to be there

    def path(self, rel: str) -> str:
        return posixpath.join(self.root, rel)

    def location(self, rel: str) -> str:
        return f"{self.url}/{rel}"

    def exists(self, rel: str) -> bool:
        return self.fs.exists(self.path(rel))

    def read_json(self, rel: str) -> dict | None:
        try:
            return json.loads(self.fs.cat_file(self.path(rel)))
        except FileNotFoundError:
            return None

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

    def put_json(self, rel: str, data) -> None:
        with tempfile.TemporaryDirectory(prefix="opacify-") as tmp:
            local = Path(tmp) / posixpath.basename(rel)
            local.write_text(json.dumps(data, indent=1))
            self.put(local, rel)

    def get(self, rel: str, local: Path) -> None:
        """Download `rel` to `local` (temporary name, then renamed: never a partial local file)."""
        local.parent.mkdir(parents=True, exist_ok=True)
        tmp = local.with_name(f".{local.name}.fetch")
        try:
            self.fs.get_file(self.path(rel), str(tmp))
            os.replace(tmp, local)
        finally:
            tmp.unlink(missing_ok=True)

    def _discard(self, path: str) -> None:
        try:
            self.fs.rm(path)
        except OSError:  # never written, or the target refuses even that: the error above says why
            pass

    def quarantine(self, rel: str, record_rel: str) -> None:
        """Move a damaged tar to .opacify/quarantine/ (kept as evidence, never blessed) and drop its record."""
        dest = f"{dataset.QUARANTINE}/{posixpath.basename(rel)}"
        try:
            if not self.direct:
                self.fs.makedirs(posixpath.dirname(self.path(dest)), exist_ok=True)
            self.fs.mv(self.path(rel), self.path(dest))
            if self.exists(record_rel):
                self.fs.rm(self.path(record_rel))
        except OSError as err:
            raise StorageError(self.location(rel), "could not move a damaged shard to quarantine", err) from err

    def clear(self) -> None:
        """--overwrite: remove the dataset at the target."""
        for rel in DATASET_ENTRIES:
            if self.exists(rel):
                self.fs.rm(self.path(rel), recursive=True)

    # -- shards ---------------------------------------------------------------------------------
    def records(self, plans: list[dataset.ShardPlan]) -> list[dict | None]:
        """The target's record of each planned shard finished there (tar and record present), else None."""
        self.fs.invalidate_cache(self.path("shards"))  # workers in other processes uploaded meanwhile
        try:
            tars = {posixpath.basename(p) for p in self.fs.ls(self.path("shards"), detail=False)}
        except FileNotFoundError:
            tars = set()
        wanted = [self.path(f"{STATE}/shards/{p.name}.json") for p in plans if f"{p.name}.tar" in tars]
        raw = self.fs.cat(wanted, on_error="omit") if wanted else {}
        found = {posixpath.basename(k).removesuffix(".json"): json.loads(v) for k, v in raw.items()}
        return [dataset.record_if_planned(found[p.name], p) if p.name in found else None for p in plans]

    def fetch_shard(self, root: Path, plan: dataset.ShardPlan) -> None:
        """A tar of this shard at the target that is not recorded as done (a grown dataset, a run killed
        between tar and record): fetched into the staging so its samples are reused, not re-rendered."""
        local = Path(root) / "shards" / f"{plan.name}.tar"
        if not local.exists() and self.exists(f"shards/{plan.name}.tar"):
            self.get(f"shards/{plan.name}.tar", local)

    def publish_shard(self, root: Path, record: dict, samples: list[dict]) -> None:
        """Assets first, then the tar, then its record (which marks the shard done); then the local tar
        is dropped (the staging folder only keeps what is not at the target yet)."""
        for rel in sorted(_asset_paths(samples)):
            self._publish_asset(Path(root), rel)
        name = record["name"].removesuffix(".tar")
        self.put(Path(root) / record["path"], record["path"])
        self.put(Path(root) / STATE / "shards" / f"{name}.json", f"{STATE}/shards/{name}.json")
        (Path(root) / record["path"]).unlink()

    def _publish_asset(self, root: Path, rel: str) -> None:
        if rel in self._assets or not (root / rel).is_file():  # not local: restaged from the target's tar
            return
        if not self.exists(rel):  # content-named: same name, same bytes
            self.put(root / rel, rel)
        self._assets.add(rel)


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


# -- reading back: verify, rebuild the manifest, info -------------------------------------------
def read_manifest(url: str) -> dict:
    target = Target(url)
    try:
        data = target.fs.cat_file(target.path("manifest.json"))
    except FileNotFoundError:
        raise FileNotFoundError(f"no dataset at {url}: {url.rstrip('/')}/manifest.json is missing") from None
    return dataset.parse_manifest(data, target.location("manifest.json"))


def verify(url: str) -> list[str]:
    """dataset.verify for a URL: each shard is downloaded once to a temporary file and checked there."""
    target, manifest = Target(url), read_manifest(url)
    expected, problems = set(manifest["members"]), []
    with tempfile.TemporaryDirectory(prefix="opacify-verify-") as tmp:
        for shard in manifest["shards"]:
            local = Path(tmp) / shard["name"]
            try:
                target.get(shard["path"], local)
            except FileNotFoundError:
                problems.append(f"{shard['name']}: missing file {target.location(shard['path'])}")
                continue
            record = f"{STATE}/shards/{shard['name'].removesuffix('.tar')}.json"
            problems += dataset.verify_shard(shard, local, expected,
                                             lambda: (target.read_json(record) or {}).get("sample_sha256", {}))
            local.unlink()
    return problems


def rebuild_manifest(url: str, recipe=None) -> dict:
    """dataset.rebuild_manifest for a URL: records and manifest rebuilt from the target's tars (each
    downloaded once and decoded). A damaged tar is moved to URL/.opacify/quarantine/ and its record
    dropped: the next run renders that shard again."""
    from generator.recipe import Recipe

    target = Target(url)
    given = recipe is not None
    state = target.read_json(f"{STATE}/recipe.json")
    if recipe is None:
        if state is None:
            raise FileNotFoundError(f"no recipe for {url}: {target.location(STATE + '/recipe.json')} is missing; "
                                    "pass the recipe (--recipe FILE)")
        recipe = Recipe.model_validate(state["recipe"])
    elif state is not None and state.get("fingerprint") != dataset.recipe_fingerprint(recipe):
        raise DatasetError(f"--recipe {recipe.name!r} differs from the recipe the dataset was made with "
                           f"({target.location(STATE + '/recipe.json')}); rebuild without --recipe")
    plans, expected = dataset.shard_plans(recipe), set(dataset.member_names(recipe))
    with tempfile.TemporaryDirectory(prefix="opacify-rebuild-") as tmp:
        scans = {}
        for plan in plans:  # decode everything first: a disagreeing recipe changes nothing
            local = Path(tmp) / f"{plan.name}.tar"
            try:
                target.get(f"shards/{plan.name}.tar", local)
            except FileNotFoundError:
                continue
            scan = scans[plan.name] = dataset._scan_tar(local, decode=True)
            scan.sha256, scan.size = dataset.sha256_file(local), local.stat().st_size
            local.unlink()  # one tar on local disk at a time
            dataset.mark_changed(scan, _old_record(target, f"{STATE}/shards/{plan.name}.json"))
        tars = sorted(posixpath.basename(p) for p in _listing(target, "shards") if p.endswith(".tar"))
        problems = dataset.judge_scans(recipe, plans, scans, expected, tars)
        if given and problems:
            raise DatasetError(dataset._disagreement(recipe, problems))
        if given:
            target.put_json(f"{STATE}/recipe.json", {"fingerprint": dataset.recipe_fingerprint(recipe),
                                                     "recipe": recipe.model_dump(mode="json")})
        records = []
        for plan in plans:
            scan, rel = scans.get(plan.name), f"{STATE}/shards/{plan.name}.json"
            record = None
            if scan is not None and (scan.damaged or scan.error or scan.unsafe):
                target.quarantine(f"shards/{plan.name}.tar", rel)
            elif scan is not None:
                record = dataset.rebuild_record(recipe, plan, Path(tmp) / f"{plan.name}.tar", _old_record(target, rel),
                                                scan)
                target.put_json(rel, record)
            records.append(dataset.record_if_planned(record, plan) if record else None)
    manifest = dataset.build_manifest(recipe, plans, records)
    target.put_json("manifest.json", manifest)
    return manifest


def _listing(target: Target, rel: str) -> list[str]:
    try:
        return target.fs.ls(target.path(rel), detail=False)
    except FileNotFoundError:
        return []


def _old_record(target: Target, rel: str) -> dict | None:
    try:
        return target.read_json(rel)
    except ValueError:  # a damaged record is rebuilt from the tar like a missing one
        return None


def tree_bytes(url: str, rel: str) -> int:
    target = Target(url)
    return target.fs.du(target.path(rel)) if target.exists(rel) else 0
