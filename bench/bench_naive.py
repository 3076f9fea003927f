"""Opacify's long-lived worker against the naive loop: one fresh process per sample.

    python bench/bench_naive.py [--samples 6] [--configs quickstart,512:3] [--spp N] [--reps 3]

Default: 6 samples at quickstart settings and 3 at 512x512 (about 6 minutes on a lightly loaded
2-core VM);
`--configs quickstart:20,512:10` for tighter figures.

The naive loop is what users do today, and what BlenderProc, DREDS and TransProteus run: one
`blender -b -P script.py` process per sample that starts Blender, rebuilds everything (factory
settings, render settings, compositor, camera, world, the scene) and renders one sample, then exits.
Here a fresh `/tmp/venv/bin/python -c ...` process that imports bpy as a module stands in for
`blender -b -P` (the same Blender build, loaded as a Python module instead of started as a binary),
and the per-sample script is Opacify's own code, so the work per sample is identical to Opacify's:
it builds a `generator.run.pipeline.Worker` (= creates the Cycles renderer) on the shared recipe,
renders exactly one sample of the shared shard plan through the worker's per-sample path (the one
`Worker.run_shard` runs: in-flight marker, `render_sample`, staging), closes the worker and exits.
After the last sample the driver tars the staged samples into the same shard + manifest that
`opacify run` writes (timed as part of the naive loop).

Opacify's way: one process imports bpy and creates the Worker once, then renders all N samples
through the same per-sample path, writes the shard and the manifest (what `Worker.run_shard` and
`pipeline.run(..., workers=1)` do) and exits.

The machine may be shared: the two loops are interleaved sample by sample (the long-lived process
waits, idle, for the next index on stdin; the order alternates every sample), so both see the same
background load. Besides wall time, each process's CPU time (user + sys, from wait4 / getrusage) is
reported: it is much less sensitive to other jobs, and on a fully loaded render node throughput is
CPU-bound. Both loops use the same recipe, settings, plan and seeds; the bench checks that both
datasets hold the same keys and the same `transparent.png` bytes.

Configurations: `quickstart` (recipes/quickstart.yaml as it is: 320x240, 32 spp, denoise) and `512`
(the same recipe at 512x512). Per configuration it prints per-sample wall and CPU times of both
loops and the ratio naive / Opacify per sample (Opacify's start-up amortised over the N samples, as
a user sees it, and Opacify's steady state, as in a long run), plus the process start and
`import bpy` cost measured separately. The code run is a frozen copy of generator/ + recipes/ taken
at start (bench/_snapshot.py), so a checkout edited during the run does not change it halfway;
`--no-snapshot` runs the live checkout.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import textwrap
import time
from pathlib import Path

from _snapshot import add_work_args, child_env, prepare_work

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SNAP = ROOT  # replaced by the snapshot folder in main()

_COMMON = """
    import json, resource, sys, time
    def cpu():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime
    t0 = time.perf_counter()
    import bpy
    t1 = time.perf_counter()
    from pathlib import Path
    from generator.dataset.manifest import write_manifest
    from generator.dataset.plan import plan_keys, shard_plans
    from generator.dataset.shards import write_shard
    from generator.dataset.staging import Staging
    from generator.run.output import prepare_output
    from generator.run.worker import Worker
    from generator.recipe import load_recipe
    spec, out = json.loads(sys.argv[1]), Path(sys.argv[2])
    recipe = load_recipe(spec["path"]).with_overrides(render=spec["render"], **spec["top"])
    (plan,) = shard_plans(recipe)
    t2 = time.perf_counter()

    def one(worker, staging, index):
        # the per-sample path of Worker.run_shard: in-flight marker, render_sample, stage
        scene_index, view_index = divmod(index, recipe.views_per_scene)
        key = plan_keys(plan)[plan.indices.index(index)]
        worker._render_with_retries(staging, index, scene_index, view_index, key, None)
        assert staging.done(key) and not staging.failures([key]), key
        return json.loads((staging.dir / key / "meta.json").read_bytes())["timings"]

    def cycles(timings):
        return timings["render_transparent_s"] + timings["render_opaque_s"]
"""

# One naive sample: a fresh process that rebuilds everything and renders one sample (the
# `blender -b -P render_one.py -- INDEX` of the naive loop).
NAIVE_CHILD = textwrap.dedent(
    _COMMON
    + """
    index = int(sys.argv[3])
    worker = Worker(recipe, out)
    staging = Staging(out, plan)
    t3 = time.perf_counter()
    timings = one(worker, staging, index)
    t4 = time.perf_counter()
    worker.close()
    t5 = time.perf_counter()
    print("RESULT " + json.dumps({"import_bpy": t1 - t0, "import_generator": t2 - t1, "renderer": t3 - t2,
                                  "sample": t4 - t3, "close": t5 - t4, "cycles": cycles(timings)}), flush=True)
"""
)

# Opacify: one process, one Worker, all samples; the next index comes on stdin (interleaving).
OPACIFY_CHILD = textwrap.dedent(
    _COMMON
    + """
    prepare_output(recipe, out, overwrite=False)
    worker = Worker(recipe, out)
    staging = Staging(out, plan)
    t3 = time.perf_counter()
    print("READY " + json.dumps({"import_bpy": t1 - t0, "import_generator": t2 - t1, "renderer": t3 - t2,
                                 "cpu": cpu()}), flush=True)
    for line in sys.stdin:
        if line.strip() == "end":
            break
        c, t = cpu(), time.perf_counter()
        timings = one(worker, staging, int(line))
        print("DONE " + json.dumps({"wall": time.perf_counter() - t, "cpu": cpu() - c,
                                    "cycles": cycles(timings)}), flush=True)
    keys = plan_keys(plan)
    write_shard(out, plan, staging.samples(keys), staging.failures(keys))
    staging.remove()
    write_manifest(out, recipe, [plan])
    worker.close()
    print("END " + json.dumps({}), flush=True)
"""
)


def _read(proc, prefix: str) -> dict:
    for line in proc.stdout:
        at = line.find(prefix + " {")  # a renderer may have printed to stdout without a newline
        if at >= 0:
            return json.loads(line[at + len(prefix) + 1 :])
    raise RuntimeError(f"child ended before printing {prefix}")


def _reap(proc) -> float:
    """Wait for `proc` with wait4: returns its CPU seconds (user + sys); exits on failure."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        sys.exit(f"child failed with exit code {proc.returncode}; its stderr is in the work folder's *.log")
    return usage.ru_utime + usage.ru_stime


def naive_sample(spec_json: str, out: Path, index: int, log) -> tuple[float, float, dict]:
    """(wall spawn-to-exit, CPU seconds, the child's timings) of one naive process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [PY, "-c", NAIVE_CHILD, spec_json, str(out), str(index)],
        cwd=SNAP,
        env=child_env(SNAP),
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
    )
    try:
        res = _read(proc, "RESULT")
        proc.stdout.read()
    finally:
        cpu = _reap(proc)
    return time.perf_counter() - t0, cpu, res


def startup_costs(reps: int) -> dict:
    """Median wall of `python -c pass`, `python -c 'import bpy'` and bpy + Opacify's modules (fresh process each)."""

    def med(code):
        walls = []
        for _ in range(reps):
            t0 = time.perf_counter()
            subprocess.run([PY, "-c", code], check=True, capture_output=True, cwd=SNAP, env=child_env(SNAP))
            walls.append(time.perf_counter() - t0)
        return statistics.median(walls)

    bare = med("pass")
    with_bpy = med("import bpy")
    full = med("import bpy, generator.run.pipeline, generator.render.cycles.session")
    return {"python": bare, "python+bpy": with_bpy, "import_bpy": with_bpy - bare, "full": full}


def png_digests(out: Path) -> dict[str, str]:
    digests = {}
    for tar in sorted((out / "shards").glob("*.tar")):
        with tarfile.open(tar) as tf:
            for member in tf.getmembers():
                if member.name.endswith(".transparent.png"):
                    digests[member.name] = hashlib.sha256(tf.extractfile(member).read()).hexdigest()
    return digests


def fmt(values) -> str:
    return " ".join(f"{v:.2f}" for v in values)


def bench_config(name: str, spec: dict, n: int, work: Path) -> dict:
    from generator.dataset.manifest import write_manifest
    from generator.dataset.plan import plan_keys, shard_plans
    from generator.dataset.shards import write_shard
    from generator.dataset.staging import Staging
    from generator.recipe import load_recipe

    spec = {**spec, "top": {"samples": n, "samples_per_shard": n}}
    recipe = load_recipe(spec["path"]).with_overrides(render=spec["render"], **spec["top"])
    spec_json = json.dumps(spec)  # children rebuild the recipe from the YAML + overrides
    r = recipe.render
    print(
        f"\n== {name}: {r.width}x{r.height}, {r.samples} spp, denoise {r.denoise}, {n} samples "
        f"(recipe seed {recipe.seed}), loops interleaved ==",
        flush=True,
    )
    out_o, out_n = work / f"{name}-opacify", work / f"{name}-naive"
    (plan,) = shard_plans(recipe)

    with open(work / f"{name}-opacify.log", "w") as log_o, open(work / f"{name}-naive.log", "w") as log_n:
        t_o0 = time.perf_counter()
        opac = subprocess.Popen(
            [PY, "-c", OPACIFY_CHILD, spec_json, str(out_o)],
            cwd=SNAP,
            env=child_env(SNAP),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log_o,
            text=True,
        )
        ready = _read(opac, "READY")
        startup_o = time.perf_counter() - t_o0
        walls_o, cpus_o, cyc_o, walls_n, cpus_n, parts = [], [], [], [], [], []

        def opacify_sample(index):
            t = time.perf_counter()
            opac.stdin.write(f"{index}\n")
            opac.stdin.flush()
            done = _read(opac, "DONE")
            walls_o.append(time.perf_counter() - t)
            cpus_o.append(done["cpu"])
            cyc_o.append(done["cycles"])

        def naive(index):
            wall, cpu, res = naive_sample(spec_json, out_n, index, log_n)
            walls_n.append(wall)
            cpus_n.append(cpu)
            parts.append(res)

        for i, index in enumerate(plan.indices):
            for step in (opacify_sample, naive) if i % 2 == 0 else (naive, opacify_sample):
                step(index)
        t = time.perf_counter()
        opac.stdin.write("end\n")
        opac.stdin.flush()
        _read(opac, "END")
        opac.stdout.read()
        cpu_o_total = _reap(opac)
        end_o = time.perf_counter() - t

        t = time.perf_counter()
        keys = plan_keys(plan)
        staging = Staging(out_n, plan)
        write_shard(out_n, plan, staging.samples(keys), staging.failures(keys))
        staging.remove()
        write_manifest(out_n, recipe, [plan])
        end_n = time.perf_counter() - t

    total_o = startup_o + sum(walls_o) + end_o
    total_n = sum(walls_n) + end_n
    print(
        f"opacify  start-up {startup_o:.2f} s (import bpy {ready['import_bpy']:.2f}, generator "
        f"{ready['import_generator']:.2f}, renderer {ready['renderer']:.2f}; {ready['cpu']:.2f} s CPU), "
        f"shard + manifest + exit {end_o:.2f} s, total {total_o:.2f} s wall, {cpu_o_total:.2f} s CPU"
    )
    print(f"opacify  per-sample wall: {fmt(walls_o)} s | CPU: {fmt(cpus_o)} s | Cycles pair: {fmt(cyc_o)} s")
    print(
        f"naive    per-sample wall (spawn-to-exit): {fmt(walls_n)} s | CPU: {fmt(cpus_n)} s | "
        f"Cycles pair: {fmt(p['cycles'] for p in parts)} s; shard + manifest {end_n:.2f} s"
    )
    mean = {k: statistics.mean(p[k] for p in parts) for k in parts[0]}
    inside = sum(mean[k] for k in ("import_bpy", "import_generator", "renderer", "sample", "close"))
    print(
        f"naive    mean per process: import bpy {mean['import_bpy']:.2f} s, import generator "
        f"{mean['import_generator']:.2f} s, renderer setup {mean['renderer']:.2f} s, sample "
        f"{mean['sample']:.2f} s (Cycles {mean['cycles']:.2f} s), close {mean['close']:.2f} s, "
        f"interpreter start + exit {statistics.mean(walls_n) - inside:.2f} s"
    )

    digests_o, digests_n = png_digests(out_o), png_digests(out_n)
    same = digests_o == digests_n and len(digests_o) == n
    shard_bytes = sum(t.stat().st_size for t in (out_o / "shards").glob("*.tar"))
    print(
        f"same keys and transparent.png bytes in both datasets: {'yes' if same else 'NO'}; "
        f"{shard_bytes / n / 1e6:.3f} MB stored per sample"
    )
    steady = walls_o[1:] or walls_o  # the first sample pays one-time Cycles setup (kernels, denoiser)
    res = {
        "name": name,
        "n": n,
        "naive": total_n / n,
        "opacify": total_o / n,
        "steady": statistics.mean(steady),
        "naive_cpu": sum(cpus_n) / n,
        "opacify_cpu": cpu_o_total / n,
        "steady_cpu": statistics.mean(cpus_o[1:] or cpus_o),
        "same": same,
    }
    res["ratio"] = res["naive"] / res["opacify"]
    res["ratio_steady"] = res["naive"] / res["steady"]
    res["ratio_cpu"] = res["naive_cpu"] / res["opacify_cpu"]
    res["ratio_cpu_steady"] = res["naive_cpu"] / res["steady_cpu"]
    print(
        f"per sample wall: naive {res['naive']:.2f} s, opacify {res['opacify']:.2f} s (start-up amortised "
        f"over {n}), opacify steady (samples 2..N) {res['steady']:.2f} s"
    )
    print(
        f"per sample CPU:  naive {res['naive_cpu']:.2f} s, opacify {res['opacify_cpu']:.2f} s, "
        f"opacify steady {res['steady_cpu']:.2f} s"
    )
    print(
        f"RATIO naive/opacify: wall {res['ratio']:.2f}x amortised, {res['ratio_steady']:.2f}x steady | "
        f"CPU {res['ratio_cpu']:.2f}x amortised, {res['ratio_cpu_steady']:.2f}x steady "
        f"(target >= 1.3x at quickstart settings)",
        flush=True,
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=6, help="samples per configuration without :N (default 6)")
    ap.add_argument(
        "--configs",
        default="quickstart,512:3",
        help="comma list of CONFIG[:SAMPLES]; CONFIG is quickstart (the recipe's own size) or a "
        "square size like 512 (default quickstart,512:3)",
    )
    ap.add_argument("--recipe", type=Path, default=ROOT / "recipes" / "quickstart.yaml")
    ap.add_argument("--spp", type=int, default=None, help="override render.samples (default: the recipe's)")
    ap.add_argument("--reps", type=int, default=3, help="repetitions of the start-up measurement")
    add_work_args(ap)
    args = ap.parse_args()

    global SNAP
    work, SNAP = prepare_work(args, "opacify-naive-")
    recipe_path = args.recipe.resolve()
    if recipe_path.is_relative_to(ROOT / "recipes"):
        recipe_path = SNAP / recipe_path.relative_to(ROOT)
    base = {"path": str(recipe_path), "render": {"samples": args.spp} if args.spp else {}}

    t_start = time.perf_counter()
    print(
        f"machine  {platform.node()} ({platform.machine()}), {len(os.sched_getaffinity(0))} cores, "
        f"load average {os.getloadavg()[0]:.2f} at start (shared machine: other jobs compete for the cores)"
    )
    print(
        f"python   {PY}; `python -c ... import bpy` stands in for `blender -b -P`; code: "
        f"{'frozen copy ' + str(SNAP) if SNAP != ROOT else 'live checkout'}"
    )
    costs = startup_costs(args.reps)
    print(
        f"start-up (median of {args.reps}): `python -c pass` {costs['python']:.3f} s, "
        f"`python -c 'import bpy'` {costs['python+bpy']:.3f} s -> import bpy {costs['import_bpy']:.3f} s; "
        f"bpy + generator (pipeline, renderer; pulls webdataset -> torch) {costs['full']:.3f} s",
        flush=True,
    )

    results = []
    for entry in args.configs.split(","):
        config, _, count = entry.strip().partition(":")
        n = int(count) if count else args.samples
        if config == "quickstart":
            spec = base
        else:
            size = int(config)
            spec = {**base, "render": {**base["render"], "width": size, "height": size}}
            config = f"{size}x{size}"
        results.append(bench_config(config, spec, n, work))

    print("\n== summary (per sample; opacify = start-up amortised / steady) ==")
    for r in results:
        print(
            f"{r['name']:>10} x{r['n']}: wall naive {r['naive']:.2f} s, opacify {r['opacify']:.2f} / "
            f"{r['steady']:.2f} s -> {r['ratio']:.2f}x / {r['ratio_steady']:.2f}x | CPU naive "
            f"{r['naive_cpu']:.2f} s, opacify {r['opacify_cpu']:.2f} / {r['steady_cpu']:.2f} s -> "
            f"{r['ratio_cpu']:.2f}x / {r['ratio_cpu_steady']:.2f}x | identical output {'yes' if r['same'] else 'NO'}"
        )
    print(f"load average at end {os.getloadavg()[0]:.2f}; {time.perf_counter() - t_start:.0f} s; work folder {work}")


if __name__ == "__main__":
    main()
