"""The dataset folder: deterministic shard plan, crash-safe staging, WebDataset shards, manifest.

    DIR/manifest.json             recipe, versions, shards (count, sha256, keys), failures
    DIR/shards/{split}-000000.tar WebDataset: one sample = members sharing a key
    DIR/meshes/<hash>.ply         every referenced mesh once
    DIR/environments/<hash>.exr   procedural HDRs
    DIR/.opacify/                 resume state: staged samples and finished-shard records

A sample is staged as a folder renamed into place when complete; a shard is tarred from its
staged samples under a temporary name and renamed when complete. Anything interrupted is
either absent or whole, so re-running the same command resumes with no duplicates or gaps.
"""

from __future__ import annotations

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
TAR_MTIME = 0  # reproducible tar files


OUTPUT_MEMBERS = {
    "transparent": ["transparent.png"], "opaque": ["opaque.png"], "mask_obj": ["mask_obj.png"],
    "mask_tr": ["mask_tr.png"], "depth": ["depth.exr"], "normal": ["normal.exr"],
    "stokes": ["stokes.exr", "polarizers.exr", "dolp.exr", "aolp.exr"],
    "plane_distance": ["plane_distance.exr"],
    "depth_raw": ["depth_raw.png"],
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
        tmp.mkdir(parents=True)
        for name, data in members.items():
            (tmp / name).write_bytes(data)
        os.replace(tmp, self.dir / key)

    def fail(self, key: str, record: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.dir / f"{key}.failed.json", record)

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
    with open(tmp, "wb") as stream:
        writer = wds.TarWriter(stream, encoder=False, mtime=TAR_MTIME)
        for sample in samples:
            writer.write(sample)
        writer.close()
    digest = sha256_file(tmp)
    os.replace(tmp, final)
    dropped = sorted({d for s in samples if "meta.json" in s
                      for d in json.loads(s["meta.json"]).get("scene", {}).get("dropped", [])})
    record = {"name": final.name, "path": f"shards/{final.name}", "count": len(samples), "sha256": digest,
              "bytes": final.stat().st_size, "keys": [s["__key__"] for s in samples], "failures": failures,
              "dropped": dropped}
    _write_json_atomic(Path(root) / STATE / "shards" / f"{plan.name}.json", record)
    return record


def shard_record(root: Path, plan: ShardPlan) -> dict | None:
    """The finished shard's record, or None when it is missing or was planned differently
    (e.g. the sample count grew and the last shard must take more samples)."""
    path = Path(root) / STATE / "shards" / f"{plan.name}.json"
    if not path.exists() or not (Path(root) / "shards" / f"{plan.name}.tar").exists():
        return None
    record = json.loads(path.read_text())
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
    wanted, samples = set(plan_keys(plan)), {}
    with tarfile.open(path) as tar:
        for info in tar:
            key, _, member = info.name.partition(".")
            if key in wanted:
                samples.setdefault(key, {})[member] = tar.extractfile(info).read()
    for key, members in samples.items():
        if not staging.done(key):
            staging.put(key, members)
    return len(samples)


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


def recipe_fingerprint(recipe: Recipe) -> str:
    """What must match to resume into an existing folder (the sample count may grow)."""
    data = recipe.model_dump(mode="json", exclude={"samples"})
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def software_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"opacify": __version__}
    for pkg in ("bpy", "mitsuba", "numpy", "trimesh", "webdataset", "OpenEXR"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def write_manifest(root: Path, recipe: Recipe, plans: list[ShardPlan], extra: dict | None = None) -> dict:
    records = [shard_record(root, p) for p in plans]
    done = [r for r in records if r is not None]
    manifest = {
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
    _write_json_atomic(Path(root) / "manifest.json", manifest)
    return manifest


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
        if sha256_file(path) != shard["sha256"]:
            problems.append(f"{shard['name']}: sha256 mismatch (file changed or corrupted)")
        try:
            members = _tar_members(path)
        except (tarfile.TarError, OSError, EOFError) as err:
            problems.append(f"{shard['name']}: unreadable tar ({err})")
            continue
        if sorted(members) != sorted(shard["keys"]):
            problems.append(f"{shard['name']}: keys differ from the manifest "
                            f"({len(members)} in the tar, {shard['count']} listed)")
        for key, names in members.items():
            if names != expected:
                problems.append(f"{shard['name']}/{key}: members {sorted(names)} != expected {sorted(expected)}")
    return problems


def _tar_members(path: Path) -> dict[str, set[str]]:
    members: dict[str, set[str]] = {}
    with tarfile.open(path) as tar:
        for info in tar:
            key, _, ext = info.name.partition(".")
            members.setdefault(key, set()).add(ext)
            tar.extractfile(info).read()  # read through: detects truncation
    return members


def read_samples(root: Path):
    """Iterate all samples of a dataset with the webdataset library (dicts of raw bytes)."""
    manifest = read_manifest(root)
    urls = [str(Path(root) / s["path"]) for s in manifest["shards"]]
    return iter(wds.WebDataset(urls, shardshuffle=False))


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
