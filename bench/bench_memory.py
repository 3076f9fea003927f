"""Memory soak: resident memory of one long-lived worker over a few hundred samples.

    python bench/bench_memory.py [--samples 200] [--every 20] [--resolution 64x48] [--spp 2]
                                 [--recipe recipes/quickstart.yaml] [--recycle-after N]

Default: one `generator.run.pipeline.Worker` in this process (as `opacify run --workers 1` runs it)
renders 200 samples of recipes/quickstart.yaml at a tiny 64x48, 2 spp (the per-sample scene build,
Blender datablocks, compositor and encoding are what can leak, not the pixel count), shard by shard
with `Worker.run_shard` (staging + tar writes included). A sample costs ~3.5 s even this small
(the fixed cost of two Cycles renders), so 200 take about 12 minutes on a 2-core VM. Every
`--every` samples it prints the resident set (VmRSS of this process and any child processes), the
Blender datablock counts (objects, meshes, materials, images, node groups) and the growth since the
first report; at the end the growth per 100 samples after warm-up, which extrapolates to long runs.

`--recycle-after N` runs `pipeline.run(..., workers=1, recycle_after=N)` instead (the worker
re-creates its renderer, a factory-reset Blender session, after N samples); the reported RSS is
the sum over this process and any child processes. The code run is
a frozen copy of generator/ + recipes/ taken at start (bench/_snapshot.py); `--no-snapshot` runs
the live checkout.
"""

from __future__ import annotations

import argparse
import inspect
import os
import platform
import tempfile
import time
from pathlib import Path

from _snapshot import snapshot

ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_mb(pid: int | None = None) -> tuple[float, float]:
    """(RSS of `pid`, RSS of `pid` plus all its descendants) in MB."""
    pid = pid or os.getpid()
    own, total, todo = _rss_kb(pid), 0, [pid]
    while todo:
        p = todo.pop()
        total += _rss_kb(p)
        todo += _children(p)
    return own / 1024, total / 1024


def datablocks() -> str:
    import sys

    if "bpy" not in sys.modules:
        return "(bpy in child processes)"
    import bpy

    d = bpy.data
    return (
        f"objects {len(d.objects)}, meshes {len(d.meshes)}, materials {len(d.materials)}, "
        f"images {len(d.images)}, node_groups {len(d.node_groups)}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--every", type=int, default=20, help="report every N samples (default 20)")
    ap.add_argument("--samples-per-shard", type=int, default=20)
    ap.add_argument("--resolution", default="64x48", help="WxH (default 64x48)")
    ap.add_argument("--spp", type=int, default=2, help="Cycles samples per pixel (default 2)")
    ap.add_argument("--recipe", type=Path, default=ROOT / "recipes" / "quickstart.yaml")
    ap.add_argument(
        "--denoise",
        choices=["recipe", "on", "off"],
        default="recipe",
        help="OpenImageDenoise on the RGB pair (default: as the recipe says)",
    )
    ap.add_argument(
        "--recycle-after",
        type=int,
        default=None,
        metavar="N",
        help="run pipeline.run(workers=1, recycle_after=N) instead of one Worker",
    )
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--no-snapshot",
        action="store_true",
        help="import the live checkout instead of a frozen copy of generator/ + recipes/",
    )
    args = ap.parse_args()

    out = args.out or Path(tempfile.mkdtemp(prefix="opacify-memsoak-"))
    snap = snapshot(out.parent / (out.name + "-code"), not args.no_snapshot)
    recipe_path = args.recipe.resolve()
    if recipe_path.is_relative_to(ROOT / "recipes"):
        recipe_path = snap / recipe_path.relative_to(ROOT)

    from generator.dataset.manifest import write_manifest
    from generator.dataset.plan import shard_plans
    from generator.recipe import load_recipe
    from generator.run import pipeline
    from generator.run import worker as worker_mod

    w, h = (int(v) for v in args.resolution.lower().split("x"))
    recipe = load_recipe(recipe_path).with_overrides(
        render={
            "width": w,
            "height": h,
            "samples": args.spp,
            "denoise": None if args.denoise == "recipe" else args.denoise == "on",
        },
        samples=args.samples,
        samples_per_shard=args.samples_per_shard,
    )
    print(
        f"machine  {platform.node()} ({platform.machine()}), {len(os.sched_getaffinity(0))} cores, load average "
        f"{os.getloadavg()[0]:.2f} at start (shared machine: timings are noisy, memory is not)"
    )
    print(
        f"recipe   {args.recipe.name}: {args.samples} samples, {w}x{h}, {args.spp} spp, denoise "
        f"{recipe.render.denoise}, {args.samples_per_shard} samples/shard -> {out}"
    )

    mode = (
        f"pipeline.run(workers=1, recycle_after={args.recycle_after})"
        if args.recycle_after is not None
        else "one Worker, Worker.run_shard per shard"
    )
    print(f"mode     {mode}")
    reports: list[tuple[int, float, float]] = []
    count = {"n": 0}
    t0 = time.perf_counter()
    base_own, base_total = tree_rss_mb()
    print(f"start    RSS {base_own:.0f} MB (python + generator imports, no renderer yet)", flush=True)

    def progress(event: dict) -> None:
        if event["event"] != "sample":
            return
        count["n"] += 1
        n = count["n"]
        if n % args.every == 0 or n == 1:
            own, total = tree_rss_mb()
            reports.append((n, own, total))
            first = reports[0][2]
            print(
                f"sample {n:4d}  {time.perf_counter() - t0:7.1f} s  RSS {total:7.1f} MB"
                + (f" (this process {own:.1f})" if total - own > 1 else "")
                + f"  growth since sample 1 {total - first:+7.1f} MB  | {datablocks()}",
                flush=True,
            )

    if args.recycle_after is not None:
        if "recycle_after" not in inspect.signature(pipeline.run).parameters:
            raise SystemExit("this checkout's pipeline.run has no recycle_after keyword yet")
        summary = pipeline.run(recipe, out, workers=1, recycle_after=args.recycle_after, progress=progress)
        assert summary.rendered == args.samples and not summary.failures, summary
    else:
        worker = worker_mod.Worker(recipe, out)
        plans = shard_plans(recipe)
        try:
            for plan in plans:
                worker.run_shard(plan, progress)
        finally:
            worker.close()
        write_manifest(out, recipe, plans)
    total_s = time.perf_counter() - t0

    print(f"\nmode     {mode}: {count['n']} samples in {total_s:.1f} s ({count['n'] / total_s * 3600:.0f} samples/h)")
    n1, _, first = reports[0]
    warm = next((r for r in reports if r[0] >= args.every), reports[0])
    last_n, _, last = reports[-1]
    print(f"RSS      sample {n1}: {first:.1f} MB, sample {warm[0]}: {warm[2]:.1f} MB, sample {last_n}: {last:.1f} MB")
    print(
        f"growth   {last - first:+.1f} MB over samples {n1}..{last_n}; after warm-up (sample {warm[0]}..{last_n}) "
        f"{last - warm[2]:+.1f} MB = {(last - warm[2]) / max(1, last_n - warm[0]) * 100:+.2f} MB per 100 samples"
    )
    peak = max(r[2] for r in reports)
    print(f"peak     {peak:.1f} MB at a report point; dataset {out}")


if __name__ == "__main__":
    main()
