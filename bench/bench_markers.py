"""Pose-plate labels against OpenCV's ArUco detector.

    python bench/bench_markers.py [--recipe recipes/marker_plate.yaml] [--views 12] [--spp 32]

Renders the first N views of a marker recipe (its own size, camera and lens; only the sample count,
spp and outputs are overridden), detects the markers with cv2.aruco (sub-pixel corners) and prints
per view: markers found, the median distance between detected corners and the stored
`corners_world` projected with the stored pose / K / distortion, its inward part (towards each
marker's centre) and the PnP (RANSAC + LM, generator.scene.set.markers.camera_pose_from_image) error
against the stored camera pose. The targets, on views with at least 4 markers: median
distance < 0.6 px on every view, PnP within 0.5 deg and 0.5 % of the distance on >= 90 % of them.
Exit status 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from _snapshot import add_work_args, prepare_work

MIN_MARKERS, MAX_MEDIAN_PX, MAX_DEG, MAX_REL, MIN_POSE_SHARE = 4, 0.6, 0.5, 0.005, 0.9


def view_figures(image: np.ndarray, meta: dict) -> dict:
    from generator.scene.set import markers

    pairs = markers.corner_offsets(image, meta)
    row = {"markers": len(pairs), "median_px": float("nan"), "inward_px": float("nan"), "deg": float("nan")}
    row["rel"] = float("nan")
    if pairs:
        found, expected = np.concatenate([p[1] for p in pairs]), np.concatenate([p[2] for p in pairs])
        centres = np.repeat([p[2].mean(0) for p in pairs], 4, axis=0)
        inward = (centres - expected) / np.linalg.norm(centres - expected, axis=1, keepdims=True)
        row["median_px"] = float(np.median(np.linalg.norm(found - expected, axis=1)))
        row["inward_px"] = float(np.median(((found - expected) * inward).sum(1)))
    pose, _ = markers.camera_pose_from_image(image, meta)
    if pose is not None:
        plate = np.array(meta["markers"]["plate_to_world"])[:3, 3]
        row["deg"], row["rel"] = markers.pose_error(pose, np.array(meta["cam_to_world"]), plate)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe", type=Path, default=Path("recipes/marker_plate.yaml"))
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--spp", type=int, default=None, help="Cycles samples (default: the recipe's)")
    ap.add_argument("--image", choices=["transparent", "opaque"], default="transparent")
    add_work_args(ap)
    args = ap.parse_args()
    data = yaml.safe_load(args.recipe.read_text())
    work, _ = prepare_work(args, "bench_markers_")
    from generator.dataset.reader import read_samples
    from generator.image_codecs import decode_png
    from generator.recipe import recipe_from_dict
    from generator.run.pipeline import run

    data.update(samples=args.views, samples_per_shard=args.views, outputs=[args.image])
    if args.spp:
        data["render"]["samples"] = args.spp
    r = data["render"]
    print(f"# {platform.node()}, {args.recipe} {r['width']}x{r['height']}, {r['samples']} spp, {args.image}.png")
    t0 = time.perf_counter()
    summary = run(recipe_from_dict(data), work / "dataset")
    assert summary.failed == 0, summary.failures
    print(f"# rendered {args.views} views in {time.perf_counter() - t0:.0f} s")
    print("| view | markers | median corner distance (px) | inward (px) | PnP rotation (deg) | PnP position (%) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for s in read_samples(work / "dataset"):
        row = view_figures(decode_png(s[f"{args.image}.png"]), json.loads(s["meta.json"]))
        rows.append(row)
        print(
            f"| {s['__key__']} | {row['markers']} | {row['median_px']:.3f} | {row['inward_px']:.3f} "
            f"| {row['deg']:.3f} | {100 * row['rel']:.3f} |",
            flush=True,
        )
    used = [row for row in rows if row["markers"] >= MIN_MARKERS]
    if not used:
        print(f"no view with >= {MIN_MARKERS} markers")
        return 1
    medians = np.array([row["median_px"] for row in used])
    posed = np.array([row["deg"] < MAX_DEG and row["rel"] < MAX_REL for row in used])
    print(
        f"views with >= {MIN_MARKERS} markers: {len(used)}/{len(rows)}; median corner distance: "
        f"median {np.median(medians):.3f} px, worst {medians.max():.3f} px (target < {MAX_MEDIAN_PX} on every view); "
        f"PnP within {MAX_DEG} deg / {100 * MAX_REL} %: {posed.sum()}/{len(used)} = {100 * posed.mean():.0f} % "
        f"(target >= {100 * MIN_POSE_SHARE:.0f} %)"
    )
    return 0 if medians.max() < MAX_MEDIAN_PX and posed.mean() >= MIN_POSE_SHARE else 1


if __name__ == "__main__":
    sys.exit(main())
