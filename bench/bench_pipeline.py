"""Pipeline throughput benchmark: wall time per sample against the Cycles floor, and memory growth.

    python bench/bench_pipeline.py [--samples 20] [--size 512] [--spp 16] [--out DIR]

Prints samples/hour, the overhead ratio (wall time per sample) / (Cycles time of the two renders),
and resident memory at sample 5 and at the last sample. One long-lived renderer renders all
samples, as a worker does in `opacify run`.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.shards import write_shard
from generator.dataset.staging import Staging
from generator.recipe import recipe_from_dict
from generator.run.worker import Worker


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--spp", type=int, default=16, help="Cycles samples per pixel")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    recipe = recipe_from_dict(
        {
            "name": "bench",
            "seed": 1234,
            "samples": args.samples,
            "samples_per_shard": args.samples,
            "render": {"width": args.size, "height": args.size, "samples": args.spp, "denoise": False},
            "transparent": {"count": [2, 4]},
            "distractors": {"count": [1, 3]},
        }
    )
    out = args.out or Path(tempfile.mkdtemp(prefix="opacify-bench-"))
    worker = Worker(recipe, out)
    (plan,) = shard_plans(recipe)
    per_sample, rss, staged = [], [], Staging(out, plan)
    t_start = time.perf_counter()
    last = t_start
    for index, key in zip(plan.indices, plan_keys(plan), strict=True):
        _, members = worker.render_sample(*divmod(index, recipe.views_per_scene))
        staged.put(key, members)
        now = time.perf_counter()
        timings = json.loads(members["meta.json"])["timings"]
        per_sample.append((now - last, timings["render_transparent_s"] + timings["render_opaque_s"]))
        rss.append(rss_mb())
        last = now
    write_shard(out, plan, staged.samples(plan_keys(plan)), [])
    staged.remove()
    total = time.perf_counter() - t_start
    worker.close()

    steady = per_sample[1:] or per_sample  # the first sample pays one-time setup (kernel load)
    wall = sum(w for w, _ in steady) / len(steady)
    floor = sum(c for _, c in steady) / len(steady)
    print(
        f"machine            {platform.node()} ({platform.processor() or platform.machine()}), "
        f"{len(__import__('os').sched_getaffinity(0))} cores"
    )
    print(f"recipe             {args.samples} samples, {args.size}x{args.size}, {args.spp} spp, pair + passes")
    print(f"total              {total:.1f} s ({args.samples / total * 3600:.0f} samples/hour incl. shard write)")
    print(f"per sample (2..N)  wall {wall:.2f} s, Cycles {floor:.2f} s -> overhead ratio {wall / floor:.3f}")
    print(f"first sample       wall {per_sample[0][0]:.2f} s, Cycles {per_sample[0][1]:.2f} s")
    i5 = min(4, len(rss) - 1)
    print(
        f"RSS                sample {i5 + 1}: {rss[i5]:.0f} MB, sample {len(rss)}: {rss[-1]:.0f} MB, "
        f"growth {rss[-1] - rss[i5]:+.0f} MB"
    )
    print(f"dataset            {out}")


if __name__ == "__main__":
    main()
