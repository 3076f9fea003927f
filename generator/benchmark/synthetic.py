"""An Opacify dataset as benchmark frames: ``transparent.png`` + ``depth_raw.png`` -> ``depth.exr``,
with ``mask_tr`` (Ω_tr) and the objects of ``mask_obj`` (table excluded, Ω_obj)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from generator.benchmark.frames import BenchmarkInputError, Frame, clean_depth
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.image_codecs import decode_png, read_exr_bytes
from generator.report.metrics import object_ids_without_table

NEEDED = ("transparent.png", "depth_raw.png", "depth.exr", "mask_tr.png", "mask_obj.png", "meta.json")


DEPTH_OUTPUTS = "outputs [transparent, depth, mask_obj, mask_tr, depth_raw] (depth_raw: sensor_depth in the recipe)"


def check_dataset(root: Path | str, needed: tuple[str, ...] = NEEDED, outputs: str = DEPTH_OUTPUTS) -> dict:
    """The manifest of ``root`` (a folder or an fsspec URL), refusing a dataset that lacks a member the
    benchmark trains on (`needed`; `outputs` says which recipe outputs render them)."""
    try:
        manifest = read_manifest(root)
    except (FileNotFoundError, ValueError) as err:
        raise BenchmarkInputError(f"--train {root}: not an Opacify dataset ({err})") from None
    missing = [m for m in needed if m not in manifest["members"]]
    if missing:
        raise BenchmarkInputError(
            f"--train {root}: the dataset lacks {missing} (it has {sorted(manifest['members'])}); render it with "
            f"{outputs}"
        )
    if not manifest["samples"]:
        raise BenchmarkInputError(f"--train {root}: the dataset has no samples")
    return manifest


def sample_frame(sample: dict) -> Frame:
    """One webdataset sample (raw member bytes) as a Frame in metres, with its own K."""
    meta = json.loads(sample["meta.json"])
    raw_mm = decode_png(sample["depth_raw.png"])
    ids = decode_png(sample["mask_obj.png"])
    return Frame(
        name=sample["__key__"],
        rgb=decode_png(sample["transparent.png"])[..., :3],
        raw=raw_mm.astype(np.float32) / 1000.0,
        gt=clean_depth(read_exr_bytes(sample["depth.exr"])["Z"]),
        mask_tr=decode_png(sample["mask_tr.png"]) > 0,
        mask_obj=np.isin(ids, object_ids_without_table(meta)),
        K=np.asarray(meta["K"], np.float64),
    )


def read_dataset(root: Path | str, limit: int | None = None) -> list[Frame]:
    """The first ``limit`` samples (all by default) of an Opacify dataset (folder or URL), in dataset order:
    a URL's shards stream through fsspec (generator.dataset.reader)."""
    check_dataset(root)
    frames = []
    for sample in read_samples(root):
        frames.append(sample_frame(sample))
        if limit is not None and len(frames) >= limit:
            break
    return frames


def median_K(frames: list[Frame]) -> np.ndarray:
    """The camera the model works in: the median intrinsics of its training frames."""
    return np.median(np.stack([f.K for f in frames]), axis=0)
