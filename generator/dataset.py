"""The dataset folder: deterministic shard plan, crash-safe staging, WebDataset shards, manifest.

    DIR/manifest.json             recipe, versions, shards (count, sha256, keys), failures
    DIR/shards/{split}-000000.tar WebDataset: one sample = members sharing a key
    DIR/meshes/<hash>.ply         every referenced mesh once
    DIR/environments/<hash>.exr   procedural HDRs
    DIR/textures/<hash>.png       image textures (the marker plate's ArUco grid)
    DIR/.opacify/                 resume state: staged samples and finished-shard records

A sample is staged as a folder renamed into place when complete; a shard is tarred from its
staged samples under a temporary name and renamed when complete. Anything interrupted is
either absent or whole, so re-running the same command resumes with no duplicates or gaps.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import shutil
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import webdataset as wds

from . import __version__
from .environments import materialize_procedural, procedural_name
from .meshes import save_ply
from .recipe import Recipe

STATE = ".opacify"
ASSET_DIRS = ("meshes", "environments", "textures")  # content-named files that samples name in meta.json
DATASET_ENTRIES = ("shards", *ASSET_DIRS, STATE, "manifest.json")  # what --overwrite removes
TAR_MTIME = 0  # reproducible tar files
DISK_ERRNOS = {28, 122, 30, 5}  # ENOSPC, EDQUOT, EROFS, EIO: the storage, not the sample, is at fault


class StorageError(OSError):
    """Writing to the dataset folder failed (disk full, quota, read-only, I/O error).

    Not a sample failure: the run stops, finished and staged samples are kept, and running the
    same command again after freeing space resumes where it stopped."""

    def __init__(self, path, what: str, cause: OSError):
        self.path = str(path)
        super().__init__(getattr(cause, "errno", None) or 0,
                         f"{what}: writing {path} failed: {cause.strerror or cause}; finished samples are kept "
                         "- free space (or fix the target) and run the same command again to resume")

    def __reduce__(self):  # picklable across process pools and Ray
        return (_storage_error, (self.errno, self.strerror, self.path))


def _storage_error(errno_, message, path):
    err = StorageError.__new__(StorageError)
    OSError.__init__(err, errno_, message)
    err.path = path
    return err


OUTPUT_MEMBERS = {
    "transparent": ["transparent.png"], "opaque": ["opaque.png"], "mask_obj": ["mask_obj.png"],
    "mask_tr": ["mask_tr.png"], "depth": ["depth.exr"], "normal": ["normal.exr"],
    "stokes": ["stokes.exr", "polarizers.exr", "dolp.exr", "aolp.exr"],
    "plane_distance": ["plane_distance.exr"],
    "depth_raw": ["depth_raw.png"],
    "per_object": ["per_object_depth.exr", "per_object_mask.exr"],
    "augmented": ["augmented.png"],
}


def member_names(recipe: Recipe, outputs=None) -> list[str]:
    """Members every sample of this recipe must have (of `outputs`, default all the recipe's)."""
    outputs = recipe.outputs if outputs is None else outputs
    names = [m for o in outputs for m in OUTPUT_MEMBERS[o]] + ["meta.json"]
    if recipe.render.linear_exr:
        names += [f"{o}.exr" for o in ("transparent", "opaque") if o in outputs]
    if "stokes" in outputs and recipe.polarization.mosaic:
        names.append("pol_raw.exr")
    return sorted(names)


@dataclass(frozen=True)
class ShardPlan:
    split: str
    shard: int
    indices: tuple[int, ...]
    views_per_scene: int = 1

    @property
    def name(self) -> str:
        return f"{self.split}-{self.shard:06d}"


def shard_plans(recipe: Recipe, samples: int | None = None) -> list[ShardPlan]:
    n = recipe.samples if samples is None else samples
    k = recipe.samples_per_shard
    return [ShardPlan(recipe.split, s, tuple(range(s * k, min(n, (s + 1) * k))), recipe.views_per_scene)
            for s in range((n + k - 1) // k)]


def select_shards(plans: list[ShardPlan], shard: int | None, num_shards: int | None) -> list[ShardPlan]:
    """Shards owned by job `shard` of `num_shards` (a SLURM array task, a k8s index)."""
    if num_shards is None:
        return plans
    return [p for p in plans if p.shard % num_shards == shard]


class DatasetStore:
    """Content-named assets of one dataset folder (implements sampling.AssetStore)."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def mesh(self, mesh: trimesh.Trimesh, face_part: np.ndarray) -> str:
        return "meshes/" + save_ply(mesh, face_part, self.root / "meshes")

    def environment(self, params: dict) -> str:
        materialize_procedural(params, self.root / "environments")
        return "environments/" + procedural_name(params)


class NamingStore(DatasetStore):
    """Names assets without writing them (dry runs, `opacify validate`, tests)."""

    def __init__(self):
        super().__init__(Path("."))

    def mesh(self, mesh, face_part) -> str:
        return "meshes/" + hashlib.sha256(np.asarray(mesh.vertices).tobytes()).hexdigest()[:16] + ".ply"

    def environment(self, params) -> str:
        return "environments/" + procedural_name(params)


class Staging:
    """Per-shard staging of finished samples under DIR/.opacify/staging/<shard>/<key>/."""

    def __init__(self, root: Path, plan: ShardPlan):
        self.dir = Path(root) / STATE / "staging" / plan.name

    def done(self, key: str) -> bool:
        return (self.dir / key).is_dir() or (self.dir / f"{key}.failed.json").exists()

    def put(self, key: str, members: dict[str, bytes]) -> None:
        tmp = self.dir / f"{key}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            tmp.mkdir(parents=True)
            for name, data in members.items():
                (tmp / name).write_bytes(data)
            os.replace(tmp, self.dir / key)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise StorageError(tmp, f"could not stage sample {key}", err) from err

    def fail(self, key: str, record: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.dir / f"{key}.failed.json", record)

    # Crash accounting. A worker marks the sample it is rendering as in flight (with its pid);
    # if that process dies (SIGKILL, os.abort in Blender, OOM kill), the marker survives it and
    # is turned into a crash record, so the retry budget `recipe.retries` also counts crashes.
    def begin(self, key: str, attempt: int) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.dir / f"{key}.inflight.json", {"key": key, "pid": os.getpid(), "attempt": attempt})

    def end(self, key: str) -> None:
        (self.dir / f"{key}.inflight.json").unlink(missing_ok=True)

    def inflight(self) -> list[dict]:
        if not self.dir.is_dir():
            return []
        return [json.loads(p.read_text()) for p in sorted(self.dir.glob("*.inflight.json"))]

    def crashes(self, key: str) -> list[dict]:
        path = self.dir / f"{key}.crashes.json"
        return json.loads(path.read_text()) if path.exists() else []

    def add_crash(self, key: str, error: str) -> None:
        """Turn the in-flight marker of `key` into a crash record (one used attempt)."""
        _write_json_atomic(self.dir / f"{key}.crashes.json", [*self.crashes(key), {"error": error}])
        self.end(key)

    def samples(self, keys: list[str]) -> list[dict]:
        out = []
        for key in keys:
            folder = self.dir / key
            if folder.is_dir():
                sample = {"__key__": key}
                sample.update({p.name: p.read_bytes() for p in sorted(folder.iterdir())})
                out.append(sample)
        return out

    def failures(self, keys: list[str]) -> list[dict]:
        return [json.loads((self.dir / f"{k}.failed.json").read_text())
                for k in keys if (self.dir / f"{k}.failed.json").exists()]

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
        try:
            self.dir.parent.rmdir()  # drop the staging folder once no shard is in flight
        except OSError:
            pass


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
    digest = sha256_file(tmp)
    os.replace(tmp, final)
    dropped = sorted({d for s in samples if "meta.json" in s
                      for d in json.loads(s["meta.json"]).get("scene", {}).get("dropped", [])})
    record = {"name": final.name, "path": f"shards/{final.name}", "count": len(samples), "sha256": digest,
              "bytes": final.stat().st_size, "keys": [s["__key__"] for s in samples], "failures": failures,
              "dropped": dropped, "sample_sha256": {s["__key__"]: sample_digest(s) for s in samples}}
    record_path = Path(root) / STATE / "shards" / f"{plan.name}.json"
    try:
        _write_json_atomic(record_path, record)
    except OSError as err:  # the tar is whole; without its record a re-run re-tars it from itself
        raise StorageError(record_path, f"could not record shard {plan.name}", err) from err
    return record


def sample_digest(sample: dict) -> str:
    """SHA-256 (16 hex digits) over one sample's member names and bytes: names the corrupted sample."""
    return _combine_digests({k: hashlib.sha256(v).digest() for k, v in sample.items() if not k.startswith("__")})


def _combine_digests(member_digests: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(member_digests):
        h.update(name.encode() + b"\0" + member_digests[name])
    return h.hexdigest()[:16]


def shard_record(root: Path, plan: ShardPlan) -> dict | None:
    """The finished shard's record, or None when it is missing or was planned differently
    (e.g. the sample count grew and the last shard must take more samples)."""
    path = Path(root) / STATE / "shards" / f"{plan.name}.json"
    if not path.exists() or not (Path(root) / "shards" / f"{plan.name}.tar").exists():
        return None
    return record_if_planned(json.loads(path.read_text()), plan)


def record_if_planned(record: dict, plan: ShardPlan) -> dict | None:
    """`record` if it covers exactly the planned keys of `plan` (rendered or failed), else None."""
    planned = set(plan_keys(plan))
    covered = set(record["keys"]) | {f["key"] for f in record["failures"]}
    return record if covered == planned else None


def plan_keys(plan: ShardPlan, views_per_scene: int | None = None) -> list[str]:
    from .scene import sample_key

    v = views_per_scene or plan.views_per_scene
    return [sample_key(i // v, i % v) for i in plan.indices]


def restage_existing(root: Path, plan: ShardPlan, staging: "Staging") -> int:
    """Move the samples of an outdated tar of this shard back into staging (no re-render)."""
    path = Path(root) / "shards" / f"{plan.name}.tar"
    if not path.exists():
        return 0
    wanted = set(plan_keys(plan))
    samples = [s for s in read_tar_samples(path) if s["__key__"] in wanted]
    for sample in samples:
        key = sample.pop("__key__")
        if not staging.done(key):
            staging.put(key, sample)
    return len(samples)


def read_tar_samples(path: Path) -> list[dict]:
    """All samples of one shard tar in order, members as bytes plus "__key__" (webdataset's grouping)."""
    samples: dict[str, dict] = {}
    with tarfile.open(path) as tar:
        for info in tar:
            key, _, member = info.name.partition(".")
            samples.setdefault(key, {"__key__": key})[member] = tar.extractfile(info).read()
    return list(samples.values())


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def write_recipe_state(root: Path, recipe: Recipe) -> None:
    """DIR/.opacify/recipe.json: the recipe a later run must match to resume (and rebuilds use)."""
    _write_json_atomic(Path(root) / STATE / "recipe.json",
                       {"fingerprint": recipe_fingerprint(recipe), "recipe": recipe.model_dump(mode="json")})


def recipe_fingerprint(recipe: Recipe) -> str:
    """What must match to resume into an existing folder (the sample count may grow)."""
    data = recipe.model_dump(mode="json", exclude={"samples"})
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def software_versions() -> dict:
    """Versions of the packages that shape a sample (a fresh copy; looked up once per process)."""
    return dict(_software_versions())


@functools.lru_cache(maxsize=1)
def _software_versions() -> tuple[tuple[str, str | None], ...]:
    # importlib.metadata scans site-packages on every call: not per sample
    from importlib.metadata import PackageNotFoundError, version

    out = [("opacify", __version__)]
    for pkg in ("bpy", "mitsuba", "numpy", "trimesh", "webdataset", "OpenEXR"):
        try:
            out.append((pkg, version(pkg)))
        except PackageNotFoundError:
            out.append((pkg, None))
    return tuple(out)


def write_manifest(root: Path, recipe: Recipe, plans: list[ShardPlan], extra: dict | None = None,
                   records: list[dict | None] | None = None) -> dict:
    """DIR/manifest.json from the shard records (those in DIR, or `records`: one per plan, None = not done)."""
    records = [shard_record(root, p) for p in plans] if records is None else records
    manifest = build_manifest(recipe, plans, records, extra)
    _write_json_atomic(Path(root) / "manifest.json", manifest)
    return manifest


def build_manifest(recipe: Recipe, plans: list[ShardPlan], records: list[dict | None],
                   extra: dict | None = None) -> dict:
    done = [r for r in records if r is not None]
    return {
        "format": "opacify-webdataset/1",
        "recipe": recipe.model_dump(mode="json"),
        "recipe_fingerprint": recipe_fingerprint(recipe),
        "versions": software_versions(),
        "members": member_names(recipe),
        "planned_samples": sum(len(p.indices) for p in plans),
        "samples": sum(r["count"] for r in done),
        "complete": len(done) == len(plans),
        "shards": [{k: r[k] for k in ("name", "path", "count", "sha256", "bytes", "keys")} for r in done],
        "failures": [f for r in done for f in r["failures"]],
        # objects left out of scenes: broken user meshes (with their path) or no room on the table
        "dropped": sorted({d for r in done for d in r.get("dropped", [])}),
        **(extra or {}),
    }


def rebuild_manifest(root: Path, recipe: Recipe | None = None) -> dict:
    """Rebuild DIR/.opacify/shards/*.json and manifest.json from the shard tars alone.

    The recipe comes from `recipe` or DIR/.opacify/recipe.json (written by every run). Each planned
    shard whose tar reads whole gets a fresh record (keys, sha256, per-sample digests, dropped
    objects from meta.json). Failures kept in an existing record are kept; a planned key absent
    from a tar without a record is recorded as failed with error "absent from the shard". Damaged
    tars are left out (the manifest is then incomplete: run again to re-render them)."""
    root = Path(root)
    if recipe is None:
        state = root / STATE / "recipe.json"
        if not state.exists():
            raise FileNotFoundError(f"no recipe for {root}: {state} is missing; pass the recipe (--recipe FILE)")
        recipe = Recipe.model_validate(json.loads(state.read_text())["recipe"])
    plans = shard_plans(recipe)
    for plan in plans:
        path = root / "shards" / f"{plan.name}.tar"
        if not path.is_file():
            continue
        old_path = root / STATE / "shards" / f"{plan.name}.json"
        record = rebuild_record(recipe, plan, path, json.loads(old_path.read_text()) if old_path.exists() else None)
        if record is not None:
            _write_json_atomic(old_path, record)
    return write_manifest(root, recipe, plans)


def rebuild_record(recipe: Recipe, plan: ShardPlan, path: Path, old: dict | None) -> dict | None:
    """A fresh shard record from the tar at `path` (None when it does not read whole); failures
    come from the `old` record where it has them."""
    members, digests, error = _scan_tar(path)
    if error is not None:
        return None
    planned = plan_keys(plan)
    keys = [k for k in planned if k in members]
    old_failures = {f["key"]: f for f in old["failures"]} if old else {}
    failures = []
    for index, key in zip(plan.indices, planned):
        if key not in members:
            failures.append(old_failures.get(key) or {
                "key": key, "index": index, "seed": recipe.seed, "attempts": None,
                "errors": ["absent from the shard (manifest rebuilt from the tars; original error unknown)"]})
    dropped = set()
    with tarfile.open(path) as tar:
        for info in tar:
            if info.name.endswith(".meta.json"):
                meta = json.loads(tar.extractfile(info).read())
                dropped.update(meta.get("scene", {}).get("dropped", []))
    name = f"{plan.name}.tar"
    return {"name": name, "path": f"shards/{name}", "count": len(keys), "sha256": sha256_file(path),
            "bytes": path.stat().st_size, "keys": keys, "failures": failures, "dropped": sorted(dropped),
            "sample_sha256": {k: digests[k] for k in keys}}


def read_manifest(root: Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"no dataset at {root}: {path} is missing")
    return json.loads(path.read_text())


def verify(root: Path) -> list[str]:
    """Every problem found re-checking the shards against the manifest (empty list = good)."""
    manifest = read_manifest(root)
    expected = set(manifest["members"])
    problems = []
    for shard in manifest["shards"]:
        path = Path(root) / shard["path"]
        if not path.is_file():
            problems.append(f"{shard['name']}: missing file {path}")
            continue
        record = Path(root) / STATE / "shards" / f"{shard['name'].removesuffix('.tar')}.json"
        problems += verify_shard(shard, path, expected, lambda: _sample_digests(record))
    return problems


def _sample_digests(record_path: Path) -> dict[str, str]:
    return json.loads(record_path.read_text()).get("sample_sha256", {}) if record_path.exists() else {}


def verify_shard(shard: dict, path: Path, expected: set[str], known_digests) -> list[str]:
    """Problems of one shard file against its manifest entry; `known_digests()` gives the record's
    per-sample digests (read only when the sha256 differs, to name the changed samples)."""
    problems = []
    sha_ok = sha256_file(path) == shard["sha256"]
    if not sha_ok:
        problems.append(f"{shard['name']}: sha256 mismatch (file changed or corrupted)")
    members, digests, error = _scan_tar(path)
    if error is not None:
        last = list(members)[-1] if members else None
        problems.append(f"{shard['name']}: unreadable tar ({error})"
                        + (f"; last sample read: {last}" if last else "; no sample readable"))
    if sorted(members) != sorted(shard["keys"]):
        missing = [k for k in shard["keys"] if k not in members]
        extra = sorted(set(members) - set(shard["keys"]))
        problems.append(f"{shard['name']}: keys differ from the manifest "
                        f"({len(members)} in the tar, {shard['count']} listed)"
                        + (f"; missing {', '.join(missing)}" if missing else "")
                        + (f"; not listed {', '.join(extra)}" if extra else ""))
    for key, names in members.items():
        if names != expected:
            problems.append(f"{shard['name']}/{key}: members {sorted(names)} != expected {sorted(expected)}")
    if not sha_ok:  # name the changed sample(s) from the per-sample digests of the shard record
        known = known_digests()
        for key, digest in digests.items():
            if key in known and known[key] != digest:
                problems.append(f"{shard['name']}/{key}: sample content changed (corrupted bytes)")
    return problems


def _scan_tar(path: Path) -> tuple[dict[str, set[str]], dict[str, str], str | None]:
    """Members per key, per-sample digests and the read error (None if the tar reads to its end)."""
    members: dict[str, set[str]] = {}
    data: dict[str, dict[str, bytes]] = {}  # member sha256 per key (not the bytes: shards are ~1 GB)
    error = None
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                key, _, ext = info.name.partition(".")
                payload = tar.extractfile(info).read()  # read through: detects truncation
                if len(payload) != info.size:
                    raise EOFError(f"member {info.name} truncated")
                members.setdefault(key, set()).add(ext)
                data.setdefault(key, {})[ext] = hashlib.sha256(payload).digest()
            end = tar.offset
        with open(path, "rb") as f:  # tarfile stops silently at a cut header: check the end marker
            f.seek(end)
            tail = f.read(1024)
        if len(tail) < 1024 or tail.strip(b"\0"):
            error = "truncated: no end-of-archive marker after the last member"
    except (tarfile.TarError, OSError, EOFError) as err:
        error = f"{type(err).__name__}: {err}"
    return members, {k: _combine_digests(v) for k, v in data.items()}, error


class CorruptShardError(RuntimeError):
    """A shard could not be read whole (truncated, bit-flipped, missing) while streaming."""


def read_samples(root: Path, on_error: str = "raise", check_sha256: bool = False):
    """Iterate all samples of a dataset with the webdataset library (dicts of raw bytes).

    on_error="raise" (default) fails loudly on a damaged shard (webdataset's reraise_exception) with
    CorruptShardError naming it; "skip" warns and goes on (warn_and_continue), yielding only whole
    samples. check_sha256=True also hashes each shard against the manifest before streaming it
    (a second read; catches bit flips inside payloads, which tar headers do not) and raises / skips
    the whole shard on a mismatch."""
    import warnings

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
    handler = wds.reraise_exception if on_error == "raise" else wds.warn_and_continue
    stream = wds.WebDataset(urls, shardshuffle=False, handler=handler, empty_check=False)

    def samples():
        iterator, url = iter(stream), None
        while True:
            try:
                sample = next(iterator)
            except StopIteration:
                return
            except Exception as err:  # noqa: BLE001 - only reached with on_error="raise"
                raise CorruptShardError(f"damaged shard while streaming {root} (after {url or 'the start'}): "
                                        f"{type(err).__name__}: {err}") from err
            url = sample.get("__url__", url)
            names = {k for k in sample if not k.startswith("__")}
            if not expected <= names:  # extra members are fine (added by exporters / tools)
                message = (f"{Path(str(url)).name}: sample {sample.get('__key__')} is incomplete "
                           f"(missing {sorted(expected - names)})")
                if on_error == "raise":
                    raise CorruptShardError(message)
                warnings.warn(f"skipping {message}", stacklevel=2)
                continue
            yield sample

    return samples()


def decode_png(data: bytes) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return img[..., ::-1].copy() if img.ndim == 3 else img


def encode_png(array: np.ndarray) -> bytes:
    import cv2

    img = array[..., ::-1] if array.ndim == 3 else array
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def tar_bytes(samples: list[dict]) -> bytes:
    """An in-memory WebDataset tar (tests, exports)."""
    stream = io.BytesIO()
    writer = wds.TarWriter(stream, encoder=False, mtime=TAR_MTIME)
    for s in samples:
        writer.write(s)
    writer.close()
    return stream.getvalue()
