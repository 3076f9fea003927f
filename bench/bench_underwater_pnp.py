"""Marker pose tracking under water: PnP error against turbidity
(Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.2 Data Pruning).

    python bench/bench_underwater_pnp.py [--views 3] [--size 640x480] [--spp 16]

Renders the marker plate of tests/test_underwater.py (12 DICT_4X4_50 markers of 5 cm, camera
0.5-0.6 m, mild OpenCV distortion behind a flat port) in pool and lake water at several
turbidities, tracks the camera with generator.scene.set.markers.camera_pose_from_image and prints the
rotation and translation errors against the stored camera poses (docs/poses-and-lenses.md).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time

import numpy as np

from generator.dataset.reader import read_samples
from generator.image_codecs import decode_png
from generator.recipe import recipe_from_dict
from generator.run.pipeline import run
from generator.scene.set import markers

WATERS = {
    "pool": {"absorption": [0.35, 0.06, 0.03], "scattering": [0.02, 0.02, 0.025]},
    "lake": {"absorption": [0.45, 0.15, 0.3], "scattering": [0.15, 0.18, 0.16]},
}
PLATE = {
    "enabled": True,
    "dictionary": "DICT_4X4_50",
    "rows": 4,
    "cols": 4,
    "size_m": 0.05,
    "spacing_m": 0.012,
    "margin_m": 0.012,
    "pixels_per_bit": 10,
}


def recipe(water: str, turbidity: float, views: int, width: int, height: int, spp: int):
    return recipe_from_dict(
        {
            "name": "pnp",
            "seed": 7,
            "samples": views,
            "views_per_scene": views,
            "samples_per_shard": views,
            "render": {"width": width, "height": height, "samples": spp},
            "camera": {
                "distance": [0.5, 0.6],
                "elevation_deg": [60, 75],
                "focal_mm": [20, 20],
                "look_at_jitter": 0.0,
                "distortion": {"model": "opencv", "coeffs": [-0.08, 0.01, 0.0005, -0.0005, 0.0]},
            },
            "markers": PLATE,
            "transparent": {"count": [1, 1], "height": [0.05, 0.07], "decorations": {}},
            "distractors": {"count": [0, 0]},
            "environment": {"strength": [1.0, 1.2]},
            "underwater": {
                "enabled": True,
                "caustics": {"probability": 0.0},
                "waters": {water: {**WATERS[water], "turbidity": [turbidity, turbidity]}},
            },
            "outputs": ["transparent"],
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--turbidity", type=float, nargs="+", default=[1.0, 5.0, 10.0, 20.0])
    args = ap.parse_args()
    width, height = map(int, args.size.split("x"))
    print(
        f"# {platform.node()} {platform.processor() or platform.machine()}, {args.size}, {args.spp} spp, "
        f"{args.views} views per row"
    )
    print(
        "| water | turbidity | scattering (1/m, G) | markers found | rotation error (deg) "
        "| translation error (% of distance) |"
    )
    print("|---|---|---|---|---|---|")
    for water in WATERS:
        for turbidity in args.turbidity:
            with tempfile.TemporaryDirectory() as out:
                t0 = time.perf_counter()
                summary = run(recipe(water, turbidity, args.views, width, height, args.spp), out)
                assert summary.failed == 0, summary.failures
                rows = []
                for s in read_samples(out):
                    meta = json.loads(s["meta.json"])
                    pose, found = markers.camera_pose_from_image(decode_png(s["transparent.png"]), meta)
                    plate = np.array(meta["markers"]["plate_to_world"])[:3, 3]
                    err = (
                        markers.pose_error(pose, np.array(meta["cam_to_world"]), plate)
                        if pose is not None
                        else (float("nan"), float("nan"))
                    )
                    rows.append((found, *err))
                    total = len(meta["markers"]["markers"])
            found, rot, rel = np.array(rows, float).T
            sigma = WATERS[water]["scattering"][1] * turbidity
            tracked = np.isfinite(rot)
            errors = (
                (
                    f"{rot[tracked].mean():.3f} (max {rot[tracked].max():.3f}) | "
                    f"{100 * rel[tracked].mean():.3f} (max {100 * rel[tracked].max():.3f})"
                )
                if tracked.any()
                else "tracking lost | tracking lost"
            )
            print(
                f"| {water} | {turbidity:g} | {sigma:.3f} | {found.mean():.1f} / {total} | {errors} |"
                f"  <!-- {time.perf_counter() - t0:.0f} s -->",
                flush=True,
            )


if __name__ == "__main__":
    main()
