"""Does the training-time sensor dropout give rendered frames the real frames' holes off the glass?

    python bench/bench_dropout.py data/sim2real --real REAL_DIR     # e.g. the ClearGrasp real-val frames
    python bench/bench_dropout.py data/sim2real --real REAL_DIR --frames 200

Reads the dataset's first --frames frames and the real frames, brings both into the benchmark's one
camera (the dataset's median K at --size, as `opacify benchmark` does), and prints the share of opaque
pixels with ground truth but no raw depth: per real frame, and as median / p10 / p90 over the rendered
frames as rendered and after `generator.benchmark.augment.sensor_dropout` (seeded). Glass coverage and
median ground-truth depth are printed beside them: the two other numbers the recipe is matched on.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from generator.benchmark.augment import sensor_dropout
from generator.benchmark.depth_completion import model_camera
from generator.benchmark.frames import to_camera
from generator.benchmark.real import read_real
from generator.benchmark.synthetic import read_dataset


def off_glass_holes(frame, raw=None) -> float:
    raw = frame.raw if raw is None else raw
    opaque = ~frame.mask_tr & (frame.gt > 0)
    return 100.0 * float(((raw == 0) & opaque).sum()) / max(1, int(opaque.sum()))


def stats(values) -> str:
    p50, p10, p90 = np.percentile(values, [50, 10, 90])
    return f"median {p50:5.1f}  p10 {p10:5.1f}  p90 {p90:5.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--real", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--size", default="320x180")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    rendered = read_dataset(args.dataset, args.frames)
    K = model_camera(rendered, size)
    rendered = [to_camera(f, K, size) for f in rendered]
    real = [to_camera(f, K, size) for f in read_real(args.real)]
    rng = np.random.default_rng(args.seed)
    augmented = [off_glass_holes(f, sensor_dropout(f.raw, f.rgb, f.gt, f.mask_tr, f.K, rng)) for f in rendered]
    print(f"off-glass pixels without raw depth, % ({len(real)} real, {len(rendered)} rendered frames at {args.size})")
    for f in real:
        print(
            f"  real {f.name:32s} {off_glass_holes(f):5.1f}   glass {100 * f.mask_tr.mean():4.1f} %  "
            f"median GT {np.median(f.gt[f.gt > 0]):.2f} m"
        )
    print(f"  real      {stats([off_glass_holes(f) for f in real])}")
    print(f"  rendered  {stats([off_glass_holes(f) for f in rendered])}")
    print(f"  augmented {stats(augmented)}")
    print(f"glass share %: real {stats([100 * f.mask_tr.mean() for f in real])}")
    print(f"               rendered {stats([100 * f.mask_tr.mean() for f in rendered])}")
    print(f"median GT m:   real {stats([np.median(f.gt[f.gt > 0]) for f in real])}")
    print(f"               rendered {stats([np.median(f.gt[f.gt > 0]) for f in rendered])}")


if __name__ == "__main__":
    main()
