"""Mitsuba polarization benchmark: seconds per sample for the scalar and LLVM variants, and Mitsuba's
share of the total sample time next to the Cycles pair of the same scenes.

    python bench/bench_polarization.py [--samples 3] [--size 512] [--spp 32] [--cycles-spp 16]

Scene loading is included in Mitsuba's time (one scene per sample, as in a real run).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from generator.recipe import load_recipe
from generator.scene.assets import DatasetStore
from generator.scene.sampling import describe, sample_scene

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--spp", type=int, default=32, help="Mitsuba samples per pixel")
    ap.add_argument("--cycles-spp", type=int, default=16)
    args = ap.parse_args()

    recipe = load_recipe(ROOT / "recipes" / "polarization_bottles.yaml")
    recipe = recipe.model_copy(
        update={
            "render": recipe.render.model_copy(
                update={"width": args.size, "height": args.size, "samples": args.cycles_spp, "denoise": False}
            )
        }
    )
    out = Path(tempfile.mkdtemp(prefix="opacify-polbench-"))
    store = DatasetStore(out)
    descs = [describe(recipe, sample_scene(recipe, i, store), 0) for i in range(args.samples)]

    from generator.render.cycles.session import CyclesRenderer
    from generator.render.mitsuba.stokes import MitsubaRenderer

    cycles = CyclesRenderer(out)
    cycles.render(descs[0])  # warm-up: kernels, first scene
    t = time.perf_counter()
    for d in descs:
        cycles.render(d)
    cycles_s = (time.perf_counter() - t) / len(descs)
    cycles.close()

    results = {}
    for preference in ("llvm", "scalar"):
        try:
            renderer = MitsubaRenderer(
                out, spp=args.spp, max_depth=recipe.polarization.max_depth, preference=preference
            )
        except Exception as err:  # noqa: BLE001 - report and go on with the other variant
            print(f"{preference:7s} unavailable: {err}")
            continue
        renderer.render(descs[0])  # warm-up: JIT kernels
        t = time.perf_counter()
        for d in descs:
            renderer.render(d)
        results[renderer.variant] = (time.perf_counter() - t) / len(descs)
        renderer.close()

    print(
        f"scenes            {args.samples} x polarization_bottles, {args.size}x{args.size}, "
        f"Mitsuba {args.spp} spp, Cycles {args.cycles_spp} spp"
    )
    print(f"Cycles pair       {cycles_s:.2f} s/sample")
    for variant, seconds in results.items():
        share = seconds / (seconds + cycles_s)
        print(f"{variant:26s} {seconds:.2f} s/sample, {share:.0%} of the sample's render time")
    if len(results) == 2:
        (a, sa), (b, sb) = results.items()
        print(f"speed-up          {sb / sa:.1f}x ({a} over {b})")


if __name__ == "__main__":
    main()
