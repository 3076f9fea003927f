"""``opacify export DIR --format controlnet OUT``: triplets as a Hugging Face ``datasets`` image folder.

Layout (what ``datasets.load_dataset(OUT)`` / ``load_dataset("imagefolder", data_dir=OUT)`` and
diffusers' ``examples/controlnet/train_controlnet.py --train_data_dir OUT`` read)::

    OUT/train/metadata.jsonl          one JSON object per triplet (below)
    OUT/train/image/<name>.png        Ī_op   target (opaque-metallic crop), uint8 RGB
    OUT/train/conditioning/<name>.png Ī_tr   masked transparent crop, uint8 RGB
    OUT/train/mask/<name>.png         M̄_tr   transparent-region mask crop, 8-bit 0/255
    OUT/export.json                   options, source dataset, counts

Each ``metadata.jsonl`` row: ``file_name`` (-> column ``image``), ``conditioning_image_file_name``
(-> ``conditioning_image``), ``mask_file_name`` (-> ``mask``), ``text`` (the prompt), and
``key``, ``object_id``, ``category``, ``crop`` (``[left, top, side, size]`` of T_B, see
``generator.train.triplets``). ``<name>`` is ``<key>_o<id>``. The ``*_file_name`` convention for extra
image columns needs ``datasets >= 3.x`` (tested with 4.0.0).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from generator.dataset.integrity import inside
from generator.dataset.manifest import read_manifest
from generator.dataset.target import Target
from generator.export.folder import prepare_folder
from generator.image_codecs import encode_png
from generator.train.loader import iter_samples
from generator.train.mask_noise import MaskAugmentation
from generator.train.triplets import sample_triplets

DEFAULT_TRIGGER = "opcfy"
DEFAULT_PROMPT = "{trigger} opaque metallic {category}"


def prompt_for(template: str, trigger: str, category: str) -> str:
    return template.format(trigger=trigger, category=category.replace("_", " ") or "object")


def export_controlnet(  # noqa: PLR0913 - one parameter per `opacify export --format controlnet` option
    root: str | Path | Target,
    out: str | Path,
    size: int = 512,
    margin: float = 0.1,
    prompt: str = DEFAULT_PROMPT,
    trigger: str = DEFAULT_TRIGGER,
    augmentation: MaskAugmentation | None = None,
    seed: int = 0,
    split: str = "train",
    min_pixels: int = 16,
    overwrite: bool = False,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Write every transparent object's triplet of dataset ``root`` into ``out``. Returns a summary."""
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    manifest = read_manifest(root)
    prepare_folder(out, overwrite, source=root, format="controlnet")
    split_dir = out / split
    for sub in ("image", "conditioning", "mask"):
        (split_dir / sub).mkdir(parents=True, exist_ok=True)
    _emit(progress, {"event": "start", "planned": manifest["samples"]})
    rows, samples = [], 0
    modalities = ("transparent", "opaque", "mask_obj", "mask_tr", "meta")
    for sample in iter_samples(root, modalities):
        for t in sample_triplets(
            sample, size=size, margin=margin, augmentation=augmentation, seed=seed, min_pixels=min_pixels
        ):
            name = f"{t.key}_o{t.object_id}.png"  # from the data: checked to stay inside OUT
            inside(split_dir / "image", name).write_bytes(encode_png(t.target))
            inside(split_dir / "conditioning", name).write_bytes(encode_png(t.masked_input))
            inside(split_dir / "mask", name).write_bytes(encode_png((t.mask > 0).astype(np.uint8) * 255))
            tr = t.transform
            rows.append(
                {
                    "file_name": f"image/{name}",
                    "conditioning_image_file_name": f"conditioning/{name}",
                    "mask_file_name": f"mask/{name}",
                    "text": prompt_for(prompt, trigger, t.category),
                    "key": t.key,
                    "object_id": t.object_id,
                    "category": t.category,
                    "crop": [tr.left, tr.top, tr.side, tr.size],
                }
            )
        samples += 1
        _emit(progress, {"event": "sample", "key": sample["__key__"]})
    tmp = split_dir / "metadata.jsonl.tmp"
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, split_dir / "metadata.jsonl")
    summary = {
        "format": "controlnet",
        "source": root.source,
        "source_name": manifest["recipe"]["name"],
        "samples": samples,
        "triplets": len(rows),
        "split": split,
        "size": size,
        "margin": margin,
        "prompt": prompt,
        "trigger": trigger,
        "seed": seed,
        "min_pixels": min_pixels,
        "augmentation": augmentation.model_dump() if augmentation is not None else None,
        "columns": {
            "image": "Ī_op target",
            "conditioning_image": "Ī_tr masked input",
            "mask": "M̄_tr",
            "text": "prompt",
        },
    }
    (out / "export.json").write_text(json.dumps(summary, indent=1))
    return summary


def _emit(progress, event):
    if progress is not None:
        progress(event)
