"""Shared fixtures. Render fixtures use the real bpy / Cycles at tiny sizes, rendered once per session."""

from __future__ import annotations

import json

import numpy as np
import pytest

from generator.dataset import store as dataset
from generator.codecs import read_exr_bytes
from generator.recipe import recipe_from_dict

TINY = {
    "name": "tiny",
    "seed": 7,
    "samples": 3,
    "views_per_scene": 2,
    "samples_per_shard": 2,
    "render": {"width": 96, "height": 72, "samples": 4},
    "camera": {"distance": [0.45, 0.6], "elevation_deg": [30, 55], "focal_mm": [30, 35]},
    "transparent": {"count": [2, 3], "decorations": {"cap": 0.8, "label": 0.8, "block": 0.8}},
    "distractors": {"count": [1, 2]},
}


def tiny_recipe(**overrides):
    data = json.loads(json.dumps(TINY))
    for key, value in overrides.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return recipe_from_dict(data)


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """A tiny dataset rendered with the real pipeline: (recipe, folder, decoded samples)."""
    from generator.run.pipeline import run

    recipe = tiny_recipe()
    out = tmp_path_factory.mktemp("rendered")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return recipe, out, [decode(s) for s in dataset.read_samples(out)]


def decode(sample: dict) -> dict:
    """Raw webdataset sample -> numpy arrays and parsed meta."""
    out = {"__key__": sample["__key__"], "meta": json.loads(sample["meta.json"])}
    for name in ("transparent", "opaque", "mask_obj", "mask_tr"):
        if f"{name}.png" in sample:
            out[name] = dataset.decode_png(sample[f"{name}.png"])
    if "depth.exr" in sample:
        out["depth"] = read_exr_bytes(sample["depth.exr"])["Z"]
    if "normal.exr" in sample:
        n = read_exr_bytes(sample["normal.exr"])
        out["normal"] = np.stack([n[c] for c in "XYZ"], axis=-1)
    return out
