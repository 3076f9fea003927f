"""The dataset folder: deterministic shard plan, crash-safe staging, WebDataset shards, manifest.

    DIR/manifest.json             recipe, versions, shards (count, sha256, keys), failures
    DIR/shards/{split}-000000.tar WebDataset: one sample = members sharing a key
    DIR/meshes/<hash>.ply         every referenced mesh once
    DIR/environments/<hash>.exr   procedural HDRs, copies of user HDRIs (.exr/.hdr)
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
import re
import shutil
import tarfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import webdataset as wds

from generator import __version__
from generator.dataset import integrity
from generator.recipe import Recipe
from generator.scene.assets import (  # noqa: F401 - re-exported for the dataset layer
    DISK_ERRNOS, DatasetStore, NamingStore, StorageError, asset_path)

STATE = ".opacify"
ASSET_DIRS = ("meshes", "environments", "textures")  # content-named files that samples name in meta.json
DATASET_ENTRIES = ("shards", *ASSET_DIRS, STATE, "manifest.json")  # what --overwrite removes
TAR_MTIME = 0  # reproducible tar files
STAGED_SHA256 = ".sha256.json"  # in each staged sample folder: its members' sha256 (Staging.put)
QUARANTINE = f"{STATE}/quarantine"  # damaged shard tars moved aside by a manifest rebuild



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





class Staging:
    """Per-shard staging of finished samples under DIR/.opacify/staging/<shard>/<key>/."""

    def __init__(self, root: Path, plan: ShardPlan):
        self.dir = Path(root) / STATE / "staging" / plan.name

    def done(self, key: str) -> bool:
        return self.intact(key) or (self.dir / f"{key}.failed.json").exists()

    def put(self, key: str, members: dict[str, bytes]) -> None:
        tmp = self.dir / f"{key}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            tmp.mkdir(parents=True)
            for name, data in members.items():
                (tmp / name).write_bytes(data)
            # the members' sha256, checked before the sample is packed or counted as done (intact)
            (tmp / STAGED_SHA256).write_text(json.dumps({n: hashlib.sha256(d).hexdigest() for n, d in members.items()}))
            shutil.rmtree(self.dir / key, ignore_errors=True)  # a damaged earlier copy, being replaced
            os.replace(tmp, self.dir / key)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise StorageError(tmp, f"could not stage sample {key}", err) from err

    def fail(self, key: str, record: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.dir / f"{key}.failed.json", record)

    # Crash accounting. A worker marks the sample it is rendering as in flight (with its pid and
    # the run it works for: the pid, host and start of the run's main process, generator.dataset.lock);
    # if the worker dies (SIGKILL, os.abort in Blender, OOM kill) while its run lives, the run turns
    # the marker into a crash record, so the retry budget `recipe.retries` also counts crashes.
    # A marker whose run died too (the whole job killed or preempted) is no crash: the next run
    # drops it (forget_earlier_runs).
    def begin(self, key: str, attempt: int, run: dict | None = None) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.dir / f"{key}.inflight.json",
                           {"key": key, "pid": os.getpid(), "attempt": attempt, "run": run})

    def end(self, key: str) -> None:
        (self.dir / f"{key}.inflight.json").unlink(missing_ok=True)

    def inflight(self) -> list[dict]:
        if not self.dir.is_dir():
            return []
        markers = []
        for path in sorted(self.dir.glob("*.inflight.json")):
            try:
                markers.append(json.loads(path.read_text()))
            except FileNotFoundError:  # that sample just finished
                pass
        return markers

    def forget_earlier_runs(self, keep_failed: bool = False) -> list[str]:
        """At the start of a run (which holds the dataset lock, so no earlier run lives): drop the
        in-flight markers earlier runs left (not crashes) and, unless `keep_failed`, their failed and
        crash records, so failed samples get a fresh budget of attempts. Returns the dropped markers' keys."""
        dropped = [m["key"] for m in self.inflight()]
        for key in dropped:
            self.end(key)
        if not keep_failed and self.dir.is_dir():
            for path in [*self.dir.glob("*.failed.json"), *self.dir.glob("*.crashes.json")]:
                path.unlink(missing_ok=True)
        return dropped

    def crashes(self, key: str) -> list[dict]:
        path = self.dir / f"{key}.crashes.json"
        return json.loads(path.read_text()) if path.exists() else []

    def add_crash(self, key: str, error: str) -> None:
        """Turn the in-flight marker of `key` into a crash record (one used attempt)."""
        _write_json_atomic(self.dir / f"{key}.crashes.json", [*self.crashes(key), {"error": error}])
        self.end(key)

    def samples(self, keys: list[str]) -> list[dict]:
        """The intact staged samples of `keys`; a damaged one is discarded (the next run renders it)."""
        out = []
        for key in keys:
            folder = self.dir / key
            if not folder.is_dir():
                continue
            problem = self.damage(key)
            if problem is not None:
                warnings.warn(f"staged sample {folder} is damaged ({problem}): discarded, it is rendered again",
                              stacklevel=2)
                shutil.rmtree(folder, ignore_errors=True)
                continue
            sample = {"__key__": key}
            sample.update({p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != STAGED_SHA256})
            out.append(sample)
        return out

    def intact(self, key: str) -> bool:
        """Whether `key` is staged with exactly the members put there, byte for byte."""
        return (self.dir / key).is_dir() and self.damage(key) is None

    def damage(self, key: str) -> str | None:
        """What is wrong with the staged folder of `key` (None: intact). A folder staged before
        checksums were written (no .sha256.json) must decode instead."""
        folder = self.dir / key
        try:
            names = {p.name for p in folder.iterdir()} - {STAGED_SHA256}
            if not (folder / STAGED_SHA256).exists():
                problems = integrity.sample_problems({n: (folder / n).read_bytes() for n in names})
                return "; ".join(problems) or None
            sums = json.loads((folder / STAGED_SHA256).read_text())
            if set(sums) != names:
                return f"members {sorted(names)} != staged {sorted(sums)}"
            changed = [n for n, h in sums.items() if hashlib.sha256((folder / n).read_bytes()).hexdigest() != h]
            return f"{', '.join(sorted(changed))} changed since staging" if changed else None
        except (OSError, ValueError) as err:
            return f"unreadable ({type(err).__name__}: {err})"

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
    from generator.scene.description import sample_key

    v = views_per_scene or plan.views_per_scene
    return [sample_key(i // v, i % v) for i in plan.indices]


def restage_existing(root: Path, plan: ShardPlan, staging: "Staging") -> int:
    """Move the samples of an outdated tar of this shard back into staging (no re-render). Of a damaged
    tar (cut, bit-flipped) only the samples that read whole and decode come back: the rest is rendered."""
    path = Path(root) / "shards" / f"{plan.name}.tar"
    if not path.exists():
        return 0
    wanted, count = set(plan_keys(plan)), 0
    for sample in whole_tar_samples(path):
        key = sample.pop("__key__")
        if key in wanted:
            count += 1
            if not staging.done(key):
                staging.put(key, sample)
    return count


def read_tar_samples(path: Path) -> list[dict]:
    """All samples of one shard tar in order, members as bytes plus "__key__" (webdataset's grouping).
    DatasetError for an entry that is not `<key>.<member>` with a sample key (e.g. /abs/path/EVIL),
    CorruptShardError for a tar that does not read whole."""
    samples: dict[str, dict] = {}
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                key, _, member = info.name.partition(".")
                integrity.check_key(key, f"{path}: entry {info.name!r}")
                if not info.isfile() or not member:
                    raise integrity.DatasetError(f"{path}: entry {info.name!r} is not a sample member file")
                data = tar.extractfile(info).read()
                if len(data) != info.size:
                    raise EOFError(f"member {info.name} truncated")
                samples.setdefault(key, {"__key__": key})[member] = data
    except (tarfile.TarError, EOFError) as err:
        raise CorruptShardError(f"{path}: damaged shard ({type(err).__name__}: {err}); "
                                "see opacify verify / --rebuild-manifest") from err
    return list(samples.values())


def whole_tar_samples(path: Path, expected: set[str] | None = None):
    """The samples of a shard tar that read whole and decode (members as bytes plus "__key__"), one at a
    time, skipping damaged ones and unsafe entries, stopping quietly where the tar is cut. The sample
    the tar broke in counts as damaged unless it has every `expected` member."""
    seen: set[str] = set()
    for group in _tar_groups(path, TarScan()):
        if group.key in seen or (group.cut and expected is None):
            continue
        seen.add(group.key)
        if not integrity.sample_problems(group.members, expected):
            yield {"__key__": group.key, **group.members}

def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # unique: SLURM jobs write manifest.json side by side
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

    The recipe comes from `recipe` (it must agree with the samples' meta.json and the stored
    recipe, else DatasetError and nothing is written) or DIR/.opacify/recipe.json. Every member of
    every sample is decoded first. A shard whose tar reads whole and decodes gets a fresh record
    (keys, sha256, per-sample digests, dropped objects); failures kept in an existing record are
    kept, planned keys absent from the tar are simply not done (the next run renders them). A
    damaged tar (cut, undecodable or unsafe members) is never blessed: its whole samples go back to
    staging, the tar to DIR/.opacify/quarantine/ and its record is dropped, so the next run
    re-renders only what was lost."""
    root = Path(root)
    recipe, given = _rebuild_recipe(root, recipe)
    plans = shard_plans(recipe)
    expected = set(member_names(recipe))
    scans = {p.name: _scan_tar(root / "shards" / f"{p.name}.tar", decode=True)
             for p in plans if (root / "shards" / f"{p.name}.tar").is_file()}
    tars = sorted(p.name for p in (root / "shards").glob("*.tar")) if (root / "shards").is_dir() else []
    for name, scan in scans.items():
        mark_changed(scan, _read_record(root / STATE / "shards" / f"{name}.json"))
    problems = judge_scans(recipe, plans, scans, expected, tars)
    if given and problems:
        raise integrity.DatasetError(_disagreement(recipe, problems))
    step, quarantined = root, []
    try:
        if given:
            step = root / STATE / "recipe.json"
            write_recipe_state(root, recipe)
        for plan in plans:
            scan, path = scans.get(plan.name), root / "shards" / f"{plan.name}.tar"
            step = record_path = root / STATE / "shards" / f"{plan.name}.json"
            if scan is None:
                continue
            if scan.damaged or scan.error or scan.unsafe:
                step = path
                moved = salvage_shard(root, plan, path, expected, set(scan.damaged))
                quarantined.append(moved.relative_to(root).as_posix())
                record_path.unlink(missing_ok=True)
                continue
            old = _read_record(record_path)
            _write_json_atomic(record_path, rebuild_record(recipe, plan, path, old, scan))
        step = root / "manifest.json"
        return write_manifest(root, recipe, plans, extra={"quarantined": quarantined} if quarantined else None)
    except StorageError:
        raise
    except OSError as err:
        raise StorageError(step, "could not rebuild the manifest", err) from err


def _rebuild_recipe(root: Path, recipe: Recipe | None) -> tuple[Recipe, bool]:
    """The recipe of a rebuild and whether it was given; a given one must match the stored one."""
    state = root / STATE / "recipe.json"
    stored = None
    if state.exists():
        try:
            stored = json.loads(state.read_text())
            stored_recipe = Recipe.model_validate(stored["recipe"])
        except (ValueError, KeyError, TypeError) as err:
            if recipe is None:
                raise integrity.DatasetError(f"{state} is unreadable ({type(err).__name__}: {str(err)[:160]}); "
                                             "pass the recipe (--recipe FILE)") from None
            stored = None
    if recipe is None:
        if stored is None:
            raise FileNotFoundError(f"no recipe for {root}: {state} is missing; pass the recipe (--recipe FILE)")
        return stored_recipe, False
    if stored is not None and stored.get("fingerprint") != recipe_fingerprint(recipe):
        raise integrity.DatasetError(f"--recipe {recipe.name!r} differs from the recipe the dataset was made with "
                                     f"({state}); rebuild without --recipe")
    return recipe, True


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text()) if path.exists() else None
    except ValueError:  # a damaged record is rebuilt from the tar like a missing one
        return None


def mark_changed(scan: "TarScan", old: dict | None) -> None:
    """Mark damaged the samples whose digest differs from the one recorded when the shard was written:
    changed bytes that still decode (an uncompressed EXR, an edited meta.json) must not be blessed."""
    known = old.get("sample_sha256", {}) if isinstance(old, dict) else {}
    for key, digest in scan.digests.items():
        if key in known and known[key] != digest:
            scan.damaged.setdefault(key, "content differs from the digest recorded when the shard was written")


def judge_scans(recipe: Recipe, plans: list[ShardPlan], scans: dict, expected: set[str], tars: list[str]) -> list[str]:
    """Where the scanned tars disagree with `recipe`: tars and keys outside its plan, samples whose
    meta.json has another key, index, seed or size, whole samples without the recipe's members.
    Marks each disagreeing sample damaged in its scan (a stored recipe: they are re-rendered)."""
    planned = {f"{p.name}.tar" for p in plans}
    problems = [f"shards/{t} is not in the recipe's plan ({len(plans)} shards for {recipe.samples} samples, "
                f"{recipe.samples_per_shard} per shard)" for t in tars if t not in planned]
    for plan in plans:
        scan = scans.get(plan.name)
        if scan is None:
            continue
        index_of = dict(zip(plan_keys(plan), plan.indices))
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
    wanted = {"key": key, "index": index, "scene_index": scene, "view_index": view, "seed": recipe.seed,
              "width": recipe.render.width, "height": recipe.render.height}
    return [f"meta.json {name} is {meta[name]!r}, the recipe gives {value!r}"
            for name, value in wanted.items() if name in meta and meta[name] != value]


def _disagreement(recipe: Recipe, problems: list[str]) -> str:
    more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
    return (f"the recipe {recipe.name!r} does not match the data: {'; '.join(problems[:3])}{more}; "
            "nothing was rewritten - pass the recipe the dataset was rendered with")


def salvage_shard(root: Path, plan: ShardPlan, path: Path, expected: set[str], damaged: set[str]) -> Path:
    """A damaged tar: its whole, decodable samples back into staging (the next run packs them with the
    re-rendered rest), the tar itself moved to DIR/.opacify/quarantine/ (evidence, never blessed)."""
    staging = Staging(root, plan)
    wanted = set(plan_keys(plan)) - damaged
    for sample in whole_tar_samples(path, expected):
        key = sample.pop("__key__")
        if key in wanted and not staging.done(key):
            staging.put(key, sample)
    folder = Path(root) / QUARANTINE
    folder.mkdir(parents=True, exist_ok=True)
    moved = folder / path.name
    n = 1
    while moved.exists():
        moved, n = folder / f"{path.stem}.{n}.tar", n + 1
    os.replace(path, moved)
    return moved


def rebuild_record(recipe: Recipe, plan: ShardPlan, path: Path, old: dict | None,
                   scan: "TarScan | None" = None) -> dict | None:
    """A fresh shard record from the tar at `path`, None when it does not read whole or a sample in it
    does not decode. Failures come from the `old` record; a planned key absent from the tar without
    a recorded failure is left out (not done: the record no longer covers the plan, so a run renders it)."""
    scan = scan or _scan_tar(path, decode=True)
    if scan.error or scan.damaged or scan.unsafe:
        return None
    planned = plan_keys(plan)
    keys = [k for k in planned if k in scan.members]
    old_failures = {f.get("key"): f for f in (old or {}).get("failures", []) if isinstance(f, dict)}
    failures = [old_failures[k] for k in planned if k not in scan.members and k in old_failures]
    dropped = {d for k in keys for d in scan.metas.get(k, {}).get("scene", {}).get("dropped", [])}
    name = f"{plan.name}.tar"
    size = path.stat().st_size if scan.size is None else scan.size
    return {"name": name, "path": f"shards/{name}", "count": len(keys), "sha256": scan.sha256 or sha256_file(path),
            "bytes": size, "keys": keys, "failures": failures, "dropped": sorted(dropped),
            "sample_sha256": {k: scan.digests[k] for k in keys}}


MANIFEST_FIELDS = ("recipe", "members", "shards", "samples", "planned_samples", "complete", "failures")
SHARD_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*\.tar")


def read_manifest(root: Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"no dataset at {root}: {path} is missing")
    return parse_manifest(path.read_bytes(), path)


def parse_manifest(data: bytes, where) -> dict:
    """manifest.json's content, checked: strict JSON, the fields readers use, safe shard names and
    keys. DatasetError (one line naming `where`) otherwise."""
    hint = "rebuild it from the shards: opacify verify DIR --rebuild-manifest"
    try:
        manifest = integrity.strict_json(data)
    except ValueError as err:
        raise integrity.DatasetError(f"{where} is not valid JSON ({type(err).__name__}: {str(err)[:120]}); {hint}") \
            from None
    if not isinstance(manifest, dict) or any(f not in manifest for f in MANIFEST_FIELDS):
        missing = [f for f in MANIFEST_FIELDS if not isinstance(manifest, dict) or f not in manifest]
        raise integrity.DatasetError(f"{where} lacks the fields {missing}; {hint}")
    for shard in manifest["shards"]:
        if not isinstance(shard, dict) or not SHARD_NAME.fullmatch(str(shard.get("name"))) \
                or shard.get("path") != f"shards/{shard.get('name')}":
            raise integrity.DatasetError(f"{where}: shard entry {str(shard)[:120]} is not "
                                         "{name: <split>-<n>.tar, path: shards/<name>, ...}")
        for key in shard.get("keys", []):
            integrity.check_key(key, f"{where}: shard {shard['name']}")
    return manifest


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
    return (_read_record(record_path) or {}).get("sample_sha256", {})


def verify_shard(shard: dict, path: Path, expected: set[str], known_digests) -> list[str]:
    """Problems of one shard file against its manifest entry; `known_digests()` gives the record's
    per-sample digests (read only when the sha256 differs, to name the changed samples). Every
    member is decoded: a sample that does not decode is named even where the sha256 matches."""
    problems = []
    sha_ok = sha256_file(path) == shard["sha256"]
    if not sha_ok:
        problems.append(f"{shard['name']}: sha256 mismatch (file changed or corrupted)")
    scan = _scan_tar(path, decode=True)
    members, digests = scan.members, scan.digests
    if scan.error is not None:
        last = list(members)[-1] if members else None
        problems.append(f"{shard['name']}: unreadable tar ({scan.error})"
                        + (f"; last sample read: {last}" if last else "; no sample readable"))
    for name in scan.unsafe[:5]:
        problems.append(f"{shard['name']}: entry {name[:120]!r} is not <key>.<member> with a sample key "
                        f"({integrity.KEY_RULE}); readers refuse this tar")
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
    for key, why in scan.damaged.items():
        problems.append(f"{shard['name']}/{key}: damaged sample ({why})")
    if not sha_ok:  # name the changed sample(s) from the per-sample digests of the shard record
        known = known_digests()
        for key, digest in digests.items():
            if key in known and known[key] != digest:
                problems.append(f"{shard['name']}/{key}: sample content changed (corrupted bytes)")
    return problems


@dataclass
class TarScan:
    """What reading one shard tar to its end found."""

    members: dict[str, set[str]] = field(default_factory=dict)  # member names per key, in tar order
    digests: dict[str, str] = field(default_factory=dict)  # sample_digest per key
    error: str | None = None  # why the tar does not read to its end
    unsafe: list[str] = field(default_factory=list)  # entries that are not <key>.<member> files
    damaged: dict[str, str] = field(default_factory=dict)  # key -> why it does not decode (decode=True)
    metas: dict[str, dict] = field(default_factory=dict)  # parsed meta.json per key (decode=True)
    cut: str | None = None  # the key being read where the tar broke
    sha256: str | None = None  # of the whole file, when the caller no longer has it (storage)
    size: int | None = None


@dataclass
class _Group:
    key: str
    members: dict[str, bytes]
    cut: bool = False  # the tar broke while (or right after) reading this sample


def _scan_tar(path: Path, decode: bool = False) -> TarScan:
    """Members per key, per-sample digests and the read error (None if the tar reads to its end);
    with `decode`, also every member decoded (integrity.sample_problems). One sample in memory at a time."""
    scan = TarScan()
    for group in _tar_groups(path, scan):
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


def _tar_groups(path: Path, scan: TarScan):
    """The tar's consecutive entries of one key as one sample; sets scan.error and scan.unsafe."""
    current = None
    try:
        with tarfile.open(path) as tar:
            for info in tar:
                key, _, member = info.name.partition(".")
                if not integrity.is_key(key) or not member or not info.isfile():
                    scan.unsafe.append(info.name)
                    continue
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
    listed = {url: set(s["keys"]) for url, s in zip(urls, shards)}  # only what the manifest lists (issue 19 #10)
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
