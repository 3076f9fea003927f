"""GPU against CPU: seconds per sample of the Cycles pair and the Mitsuba Stokes render, one run.

    python bench/bench_device.py [--samples 4] [--size 512] [--spp 64] [--stokes]

Renders the same samples with `render.device: cpu` and `render.device: gpu` (each in a fresh
worker, one after the other) and prints the device each run really used: Cycles' OptiX / CUDA /
HIP / oneAPI backend or `cpu` after the fallback, and the Mitsuba variant (cuda_* or llvm_*).
On a machine without a GPU the gpu run falls back to the CPU with a warning, and the ratio is ~1.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

from generator.dataset.plan import shard_plans
from generator.recipe import recipe_from_dict
from generator.run.worker import Worker


def run(device: str, args) -> dict:
    outputs = ["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal"] + (["stokes"] if args.stokes else [])
    recipe = recipe_from_dict(
        {
            "name": "bench",
            "seed": 99,
            "samples": args.samples,
            "samples_per_shard": args.samples,
            "outputs": outputs,
            "render": {
                "width": args.size,
                "height": args.size,
                "samples": args.spp,
                "denoise": False,
                "device": device,
            },
            "polarization": {"samples": args.spp},
            "transparent": {"count": [2, 4]},
            "distractors": {"count": [1, 2]},
        }
    )
    out = Path(tempfile.mkdtemp(prefix=f"opacify-bench-{device}-"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        worker = Worker(recipe, out)
        startup = time.perf_counter() - t0
    (plan,) = shard_plans(recipe)
    walls, cycles, mitsuba, meta = [], [], [], {}
    for index in plan.indices:
        t = time.perf_counter()
        _, members = worker.render_sample(*divmod(index, recipe.views_per_scene))
        walls.append(time.perf_counter() - t)
        meta = json.loads(members["meta.json"])
        cycles.append(meta["timings"]["render_transparent_s"] + meta["timings"]["render_opaque_s"])
        mitsuba.append(meta["timings"].get("mitsuba_s", 0.0))
    worker.close()
    steady = slice(1, None) if len(walls) > 1 else slice(None)  # the first sample loads kernels
    mean = lambda xs: sum(xs[steady]) / len(xs[steady])  # noqa: E731
    return {
        "device": device,
        "used": meta["render"]["device_used"],
        "variant": meta.get("polarization", {}).get("variant", "-"),
        "startup_s": startup,
        "wall_s": mean(walls),
        "cycles_s": mean(cycles),
        "mitsuba_s": mean(mitsuba),
        "warnings": sorted({str(w.message) for w in caught}),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--stokes", action="store_true", help="also render Mitsuba Stokes images")
    args = ap.parse_args()
    print(
        f"machine  {platform.node()} ({platform.processor() or platform.machine()}); "
        f"{args.samples} samples {args.size}x{args.size}, {args.spp} spp"
    )
    results = [run(d, args) for d in ("cpu", "gpu")]
    for r in results:
        print(
            f"{r['device']:>4}: used {r['used']:<6} mitsuba {r['variant']:<28} start {r['startup_s']:.1f} s, "
            f"per sample {r['wall_s']:.2f} s (Cycles pair {r['cycles_s']:.2f} s, Mitsuba {r['mitsuba_s']:.2f} s)"
        )
        for w in r["warnings"]:
            print(f"      warning: {w}")
    cpu, gpu = results
    print(
        f"speed-up gpu / cpu: {cpu['wall_s'] / gpu['wall_s']:.2f}x per sample, "
        f"{cpu['cycles_s'] / gpu['cycles_s']:.2f}x Cycles"
    )


if __name__ == "__main__":
    main()
