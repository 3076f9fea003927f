"""Framing's effect on how much of the frame the glass fills, without a render engine.

python bench/bench_framing.py [--recipe recipes/quickstart.yaml] [--scenes 12] [--size 320x240]

Per framing setting, over the first `scenes` scenes (view 0): the transparent objects' coverage of
the frame (glass pixels of the z-buffer of tests/synthetic.py, occlusion included: what mask_tr
holds), any object's coverage (table excluded), the share of the glass surface points inside the
image, and framing's record (met, redraws, clamped). Sampling only: no Cycles.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from synthetic import zbuffer_render  # noqa: E402  (the tests' z-buffer: exact masks of the meshes)

from generator.labels.masks import TRANSPARENT_PASS_INDEX  # noqa: E402
from generator.recipe import recipe_from_dict  # noqa: E402
from generator.scene.assets import DatasetStore  # noqa: E402
from generator.scene.sampling import describe, sample_scene  # noqa: E402

SETTINGS = {
    "unframed": ({}, None),
    "fill 0.25-0.6": ({"fill": [0.25, 0.6]}, None),
    "fill 0.25-0.6, distance 0.3-2.5": ({"fill": [0.25, 0.6]}, [0.3, 2.5]),
    "fill 0.7-1.0, min_visible 0.95, distance 0.3-2.5": ({"fill": [0.7, 1.0], "min_visible": 0.95}, [0.3, 2.5]),
}


def measure(data: dict, scenes: int, root: Path) -> dict:
    recipe = recipe_from_dict(data)
    store = DatasetStore(root)
    glass, objects, inside, met, redraws, clamped = [], [], [], [], [], []
    for scene in range(scenes):
        desc = describe(recipe, sample_scene(recipe, scene, store), 0)
        raw = zbuffer_render(root, desc, opaque=False)
        table = next(o.id for o in desc.objects if o.category == "table")
        glass.append(float(np.mean(raw.material_index == TRANSPARENT_PASS_INDEX)))
        objects.append(float(np.mean((raw.object_index > 0) & (raw.object_index != table))))
        f = desc.camera.framing
        if f is not None:
            inside.append(f.visible if f.visible is not None else np.nan)
            met.append(f.met)
            redraws.append(f.redraws)
            clamped.append(f.clamped)
    pct = lambda xs, q: 100 * float(np.nanpercentile(xs, q)) if xs else float("nan")  # noqa: E731
    return {
        "glass median %": pct(glass, 50),
        "glass p10 %": pct(glass, 10),
        "glass p90 %": pct(glass, 90),
        "objects median %": pct(objects, 50),
        "glass points in image median %": pct(inside, 50),
        "met": f"{sum(met)}/{len(met)}" if met else "-",
        "mean redraws": float(np.mean(redraws)) if redraws else float("nan"),
        "clamped": f"{sum(clamped)}/{len(clamped)}" if clamped else "-",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", default=str(ROOT / "recipes" / "quickstart.yaml"))
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--size", default="320x240")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    base = yaml.safe_load(Path(args.recipe).read_text())
    base["render"] = {**base.get("render", {}), "width": w, "height": h}
    warnings.simplefilter("ignore", RuntimeWarning)  # unmet views are counted in the table instead
    for name, (framing, distance) in SETTINGS.items():
        data = {**base, "camera": {**base.get("camera", {}), "framing": framing}}
        if distance:
            data["camera"]["distance"] = distance
        with tempfile.TemporaryDirectory(prefix="opacify-framingbench-") as tmp:
            row = measure(data, args.scenes, Path(tmp))
        print(f"{name}: " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))


if __name__ == "__main__":
    main()
