"""Throughput and scaling: samples/hour with 1 and 2 workers, process pool and Ray, per recipe.

    python bench/bench_scaling.py [--runs quickstart:8:2,tabletop:6:3] [--resolution 160x120]
                                  [--render-samples 16] [--threads 1] [--no-ray] [--mitsuba 2]

Every run is a fresh Python process calling `generator.run.pipeline.run(recipe, out, workers=W,
backend=B)` - exactly what `opacify run RECIPE --workers W [--backend ray]` calls - on a fresh
dataset folder, for W = 1, 2 and B = process, ray. The Ray runs start a local instance with
`ray.init(num_cpus=2)` first (on a cluster it would be `--address auto`), and reserve
`--num-cpus-per-worker` = the Cycles threads of a worker per actor.

Threads: by default every worker renders with `--threads 1` Cycles thread (recipe `render.threads`),
so W workers use W cores and the scaling efficiency throughput_2 / (2 x throughput_1) measures how
well workers scale, not how well Cycles threads do. `--threads 0` uses Opacify's default instead
(cpu_count // W threads per worker: on 2 cores one worker already uses both, and the efficiency so
defined cannot exceed about 0.5 there).

Each run: RECIPE:SAMPLES:SAMPLES_PER_SHARD (enough shards for 2 workers). Sizes default to a small
160x120 at 16 spp so the whole bench takes about 7 minutes on a 2-core VM; `--resolution native
--render-samples 0` keeps each recipe's own settings. Printed per run: end-to-end samples/hour
(process spawn to exit: imports, Ray start, renderer setup, shard + manifest writes) and
rendering samples/hour (after every worker's first sample, i.e. without start-up), the CPU
seconds per sample of the whole process tree (the run's process, pool workers, Ray's daemons and
actors; /proc polled every 0.25 s) and the average stored bytes per sample. On a machine shared
with other jobs the wall-clock efficiency only says how many cores were free; the CPU efficiency
(CPU s per sample at W=1 / at W) is a second opinion, with two biases of its own: a worker with
1 Cycles thread still runs multi-threaded parts (Embree BVH builds, OpenImageDenoise, which take
all cores) and its thread pools spin on an idle core, which inflates W=1's CPU time; and Ray's
daemons' start-up CPU (~10 processes) is spread over only a few samples. `--mitsuba N` (default 2;
0 = off) also renders N samples of recipes/polarization_bottles.yaml at the same size and reports
Mitsuba's share of the sample time.
Last, it times the end-of-run manifest assembly and the resume scan over `--manifest-shards` fake
shard records (default 578: TransCG's 57,715 frames at 100 samples per shard) on the local disk.
The code run is a frozen copy of generator/ + recipes/ taken at start (bench/_snapshot.py);
`--no-snapshot` runs the live checkout.
"""

from __future__ import annotations

import argparse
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

RUN_CHILD = textwrap.dedent("""
    import json, os, sys, threading, time
    t0 = time.perf_counter()
    TICK = os.sysconf("SC_CLK_TCK")
    seen = {}  # pid -> own CPU seconds (utime + stime) when last polled: this process and descendants

    def poll():
        todo = [os.getpid()]
        while todo:
            pid = todo.pop()
            try:
                fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
                seen[pid] = (int(fields[11]) + int(fields[12])) / TICK
                for task in os.listdir(f"/proc/{pid}/task"):
                    todo += [int(k) for k in open(f"/proc/{pid}/task/{task}/children").read().split()]
            except (OSError, ValueError, IndexError):
                pass

    stop = threading.Event()
    def poller():
        while not stop.wait(0.25):
            poll()
    threading.Thread(target=poller, daemon=True).start()
    from pathlib import Path
    from generator.run import pipeline
    from generator.recipe import load_recipe
    cfg = json.loads(sys.argv[1])
    spec = cfg["recipe"]
    recipe = load_recipe(spec["path"]).with_overrides(render=spec["render"], **spec["top"])
    t_ray = 0.0
    options = None
    if cfg["backend"] == "ray":
        import ray
        t = time.perf_counter()
        ray.init(num_cpus=cfg["ray_cpus"], include_dashboard=False, log_to_driver=False)
        t_ray = time.perf_counter() - t
        options = {"num_cpus_per_worker": cfg["cpus_per_worker"]}
    marks = []
    def progress(event):
        if event["event"] == "sample":
            marks.append(time.perf_counter() - t0)
    t1 = time.perf_counter()
    summary = pipeline.run(recipe, Path(cfg["out"]), workers=cfg["workers"], backend=cfg["backend"],
                           ray_options=options, progress=progress)
    t2 = time.perf_counter()
    poll()
    stop.set()
    if cfg["backend"] == "ray":
        ray.shutdown()
    assert summary.rendered == recipe.samples and not summary.failures, summary
    print("\\nRESULT " + json.dumps({"imports": t1 - t0 - t_ray, "ray_init": t_ray, "run": t2 - t1,
                                  "marks": marks, "cpu": sum(seen.values()), "pids": len(seen)}))
""")


def build(spec: dict):
    from generator.recipe import load_recipe

    return load_recipe(spec["path"]).with_overrides(render=spec["render"], **spec["top"])


def run_once(spec: dict, out: Path, workers: int, backend: str, threads: int) -> dict:
    """One fresh process running pipeline.run on the recipe `spec` (YAML path + overrides)."""
    cpus = os.cpu_count() or 2
    per_worker = threads or max(1, cpus // workers)
    spec = {**spec, "render": {**spec["render"], "threads": per_worker}}
    recipe = build(spec)
    cfg = {
        "recipe": spec,
        "out": str(out),
        "workers": workers,
        "backend": backend,
        "ray_cpus": 2,
        "cpus_per_worker": per_worker,
    }
    t0 = time.perf_counter()
    proc = subprocess.run(
        [PY, "-c", RUN_CHILD, json.dumps(cfg)], cwd=SNAP, env=child_env(SNAP), capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"run failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    at = proc.stdout.rfind("RESULT {")  # renderers may print to stdout without a newline
    if at < 0:
        sys.exit(f"run printed no RESULT:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    res = json.loads(proc.stdout[at + 7 :].splitlines()[0])
    n, marks = recipe.samples, res["marks"]
    steady = (n - workers) / (marks[-1] - marks[workers - 1]) * 3600 if n > workers else float("nan")
    shard_bytes = sum(p.stat().st_size for p in (out / "shards").glob("*.tar"))
    return {
        "wall": wall,
        "e2e": n / wall * 3600,
        "steady": steady,
        "threads": per_worker,
        "bytes_per_sample": shard_bytes / n,
        "cpu_per_sample": res["cpu"] / n,
        **res,
    }


def mitsuba_share(out: Path) -> tuple[float, float, float]:
    """Mean Mitsuba seconds, mean Cycles render seconds and mean sample seconds from meta.json timings."""
    mi, cy, total = [], [], []
    for tar in sorted((out / "shards").glob("*.tar")):
        with tarfile.open(tar) as tf:
            for member in tf.getmembers():
                if member.name.endswith(".meta.json"):
                    t = json.loads(tf.extractfile(member).read())["timings"]
                    mi.append(t["mitsuba_s"])
                    cy.append(t["render_s"])
                    total.append(t["sample_s"] + t["render_s"] + t["mitsuba_s"] + t.get("encode_s", 0.0))
    return statistics.mean(mi), statistics.mean(cy), statistics.mean(total)


def manifest_assembly(root: Path, shards: int, per_shard: int = 100) -> None:
    """Time the end-of-run manifest assembly over `shards` fake shard records (one JSON file each, with
    the keys and per-sample digests a real record has; empty tar files) on this machine's disk."""
    from generator.dataset import layout
    from generator.dataset.manifest import write_manifest
    from generator.dataset.plan import plan_keys, shard_plans
    from generator.dataset.target import Target
    from generator.recipe import load_recipe

    recipe = load_recipe(SNAP / "recipes" / "quickstart.yaml").with_overrides(
        samples=shards * per_shard, samples_per_shard=per_shard
    )
    plans = shard_plans(recipe)
    (root / "shards").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for plan in plans:
        keys = plan_keys(plan)
        (root / "shards" / f"{plan.name}.tar").touch()
        layout.write_json_atomic(
            root / layout.record_rel(plan.name),
            {
                "name": f"{plan.name}.tar",
                "path": f"shards/{plan.name}.tar",
                "count": len(keys),
                "sha256": "0" * 64,
                "bytes": 0,
                "keys": keys,
                "failures": [],
                "dropped": [],
                "sample_sha256": {k: "0" * 16 for k in keys},
            },
        )
    t1 = time.perf_counter()
    manifest = write_manifest(root, recipe, plans)
    t2 = time.perf_counter()
    todo = [
        p for p, r in zip(plans, Target(root).records(plans), strict=True) if r is None
    ]  # what every run() does first
    t3 = time.perf_counter()
    record_kb = (root / layout.record_rel(plans[0].name)).stat().st_size / 1024
    print(f"\n== manifest assembly: {shards} shard records x {per_shard} samples ({recipe.samples} samples) ==")
    print(
        f"write records {t1 - t0:.2f} s ({record_kb:.1f} KB each) | write_manifest {t2 - t1:.2f} s "
        f"-> manifest.json {(root / 'manifest.json').stat().st_size / 1e6:.2f} MB, {manifest['samples']} samples | "
        f"resume scan (Target.records of every plan) {t3 - t2:.2f} s, {len(todo)} left",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--runs",
        default="quickstart:8:2,tabletop:6:3",
        help="comma list of RECIPE:SAMPLES:SAMPLES_PER_SHARD (recipes/RECIPE.yaml)",
    )
    ap.add_argument("--resolution", default="160x120", help="WxH for every recipe, or 'native' (default 160x120)")
    ap.add_argument("--render-samples", type=int, default=16, help="Cycles spp; 0 = the recipe's (default 16)")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="Cycles threads per worker (default 1; 0 = Opacify's default cpu_count // workers)",
    )
    ap.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray backend")
    ap.add_argument("--mitsuba", type=int, default=2, help="polarization samples for the Mitsuba share (0 = off)")
    ap.add_argument(
        "--manifest-shards",
        type=int,
        default=578,
        help="shard records for the manifest-assembly timing (default 578 = TransCG's 57,715 "
        "frames at 100 samples/shard; 0 = off)",
    )
    add_work_args(ap)
    args = ap.parse_args()

    global SNAP
    work, SNAP = prepare_work(args, "opacify-scaling-")

    def prepare(name: str, samples: int, per_shard: int | None = None) -> dict:
        render = {}
        if args.resolution != "native":
            w, h = (int(v) for v in args.resolution.lower().split("x"))
            render.update(width=w, height=h)
        if args.render_samples:
            render["samples"] = args.render_samples
        return {
            "path": str(SNAP / "recipes" / f"{name}.yaml"),
            "render": render,
            "top": {"samples": samples, "samples_per_shard": per_shard or samples},
        }

    workers = [int(w) for w in args.workers.split(",")]
    backends = ["process"] + ([] if args.no_ray else ["ray"])
    print(
        f"machine  {platform.node()} ({platform.machine()}), {len(os.sched_getaffinity(0))} cores, load average "
        f"{os.getloadavg()[0]:.2f} at start (shared machine: other jobs compete for the cores)"
    )
    try:
        import ray

        print(f"ray      {ray.__version__}, local ray.init(num_cpus=2)")
    except ImportError:
        backends = ["process"]
        print("ray      not installed: process backend only")

    table = []
    for entry in args.runs.split(","):
        name, samples, per_shard = entry.strip().split(":")
        spec = prepare(name, int(samples), int(per_shard))
        recipe = build(spec)
        r = recipe.render
        print(
            f"\n== {name}: {recipe.samples} samples in {recipe.samples // recipe.samples_per_shard} shards, "
            f"{r.width}x{r.height}, {r.samples} spp, max_bounces {r.max_bounces}, denoise {r.denoise}, "
            f"views/scene {recipe.views_per_scene} ==",
            flush=True,
        )
        for backend in backends:
            base = None
            for w in workers:
                res = run_once(spec, work / f"{name}-{backend}-w{w}", w, backend, args.threads)
                base = base or res
                eff = res["e2e"] / (w * base["e2e"])
                eff_steady = res["steady"] / (w * base["steady"])
                eff_cpu = base["cpu_per_sample"] / res["cpu_per_sample"]
                print(
                    f"{backend:>7} workers={w} ({res['threads']} thread(s) each): wall {res['wall']:6.1f} s "
                    f"(imports {res['imports']:.1f} s, ray.init {res['ray_init']:.1f} s, run {res['run']:.1f} s) | "
                    f"{res['e2e']:7.0f} samples/h end-to-end, {res['steady']:7.0f} samples/h rendering | "
                    f"efficiency {eff:.2f} e2e, {eff_steady:.2f} rendering | "
                    f"CPU {res['cpu_per_sample']:.1f} s/sample ({res['pids']} processes) -> efficiency "
                    f"{eff_cpu:.2f} | {res['bytes_per_sample'] / 1e6:.3f} MB/sample",
                    flush=True,
                )
                table.append((name, backend, w, res, eff, eff_steady, eff_cpu))

    if args.mitsuba:
        spec = prepare("polarization_bottles", args.mitsuba)
        recipe = build(spec)
        r = recipe.render
        print(
            f"\n== polarization_bottles: {args.mitsuba} samples, {r.width}x{r.height}, {r.samples} Cycles spp, "
            f"{recipe.polarization.samples} Mitsuba spp (variant {recipe.polarization.variant}), 1 worker ==",
            flush=True,
        )
        out = work / "polarization-process-w1"
        res = run_once(spec, out, 1, "process", args.threads)
        mi, cy, total = mitsuba_share(out)
        print(
            f"process workers=1: wall {res['wall']:.1f} s, {res['e2e']:.0f} samples/h end-to-end | per sample: "
            f"Mitsuba {mi:.2f} s, Cycles {cy:.2f} s of {total:.2f} s -> Mitsuba share {mi / total:.0%}"
        )

    if args.manifest_shards:
        manifest_assembly(work / "manifest-bench", args.manifest_shards)

    print(
        "\n== summary (samples/hour: end-to-end / rendering; efficiency = thr_W / (W x thr_1); "
        "CPU efficiency = CPU s per sample at W=1 / at W) =="
    )
    for name, backend, w, res, eff, eff_steady, eff_cpu in table:
        print(
            f"{name:>11} {backend:>7} W={w}: {res['e2e']:6.0f} / {res['steady']:6.0f} samples/h, "
            f"efficiency {eff:.2f} / {eff_steady:.2f}, CPU {res['cpu_per_sample']:.1f} s/sample, "
            f"CPU efficiency {eff_cpu:.2f}"
        )
    print(f"load average at end {os.getloadavg()[0]:.2f}; work folder {work}")


if __name__ == "__main__":
    main()
