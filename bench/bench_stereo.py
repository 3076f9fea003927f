"""Active-stereo raw depth cost: the two IR renders against the RGB pair of the same samples.

python bench/bench_stereo.py [--samples 3] [--size 640x480] [--spp 32] [--ir-spp 16]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from generator.recipe import recipe_from_dict
from generator.scene.assets import DatasetStore
from generator.scene.sampling import describe, sample_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--spp", type=int, default=32, help="Cycles samples of the RGB pair")
    ap.add_argument("--ir-spp", type=int, default=16, help="Cycles samples of each IR render")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    recipe = recipe_from_dict(
        {
            "seed": 5,
            "samples": args.samples,
            "render": {"width": w, "height": h, "samples": args.spp},
            "outputs": ["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "depth_raw"],
            "sensor_depth": {"model": "stereo", "stereo": {"samples": args.ir_spp}},
        }
    )
    out = Path(tempfile.mkdtemp(prefix="opacify-stereobench-"))
    descs = [describe(recipe, sample_scene(recipe, i, DatasetStore(out)), 0) for i in range(args.samples)]

    from generator.labels.sensor_depth import stereo_raw_depth
    from generator.render.cycles.session import CyclesRenderer
    from generator.render.cycles.stereo_ir import render_ir_pair

    renderer = CyclesRenderer(out)
    renderer.render(descs[0])  # warm-up
    pair = ir = match = 0.0
    for d in descs:
        t0 = time.perf_counter()
        renderer.render(d)
        t1 = time.perf_counter()
        left, right = render_ir_pair(renderer, d, recipe.sensor_depth)
        t2 = time.perf_counter()
        stereo_raw_depth(left, right, d.camera.K, recipe.sensor_depth)
        t3 = time.perf_counter()
        pair, ir, match = pair + t1 - t0, ir + t2 - t1, match + t3 - t2
    renderer.close()
    n = len(descs)
    print(f"samples           {n} at {w}x{h}: RGB pair {args.spp} spp, IR pair {args.ir_spp} spp, no denoise")
    print(f"RGB pair          {pair / n:.2f} s/sample")
    print(f"IR pair           {ir / n:.2f} s/sample ({ir / pair:.2f}x the RGB pair)")
    print(f"SGBM matching     {match / n:.3f} s/sample")


if __name__ == "__main__":
    main()
