"""Where everything lives in a dataset folder, and the atomic JSON write every writer of it uses.

    DIR/manifest.json             recipe, versions, shards (count, sha256, keys), failures
    DIR/shards/{split}-000000.tar WebDataset: one sample = members sharing a key
    DIR/meshes/<hash>.ply         every referenced mesh once
    DIR/environments/<hash>.exr   procedural HDRs, copies of user HDRIs (.exr/.hdr)
    DIR/textures/<hash>.png       image textures (the marker plate's ArUco grid)
    DIR/.opacify/                 resume state: recipe.json, staged samples, finished-shard records

A sample is staged as a folder renamed into place when complete; a shard is tarred from its
staged samples under a temporary name and renamed when complete. Anything interrupted is
either absent or whole, so re-running the same command resumes with no duplicates or gaps.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

from generator.storage import DatasetError

STATE = ".opacify"
ASSET_DIRS = ("meshes", "environments", "textures")  # content-named files that samples name in meta.json
DATASET_ENTRIES = ("shards", *ASSET_DIRS, STATE, "manifest.json")  # what --overwrite removes
QUARANTINE = f"{STATE}/quarantine"  # damaged shard tars moved aside by a manifest rebuild
RECIPE_STATE = f"{STATE}/recipe.json"  # the recipe a resume must match


def record_rel(shard_name: str) -> str:
    """The finished-shard record of shard `shard_name` ("train-000000"), dataset-relative."""
    return f"{STATE}/shards/{shard_name}.json"


def write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # unique: SLURM jobs write manifest.json side by side
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def parse_state(
    data: bytes | str, where, way_out: str, valid: Callable[[object], bool] = lambda v: isinstance(v, dict)
):
    """One of the run's own state files (under .opacify/), parsed; a damaged one (not JSON, or not the
    shape `valid` wants) is one DatasetError line naming it and `way_out`: what to delete or run."""
    try:
        value = json.loads(data)
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        why = f"not JSON: {' '.join(str(err).split())[:120]}"
    else:
        why = None if valid(value) else f"holds a {type(value).__name__}, not the state Opacify writes there"
    if why:
        raise DatasetError(f"{where} is damaged ({why}); {way_out}")
    return value
