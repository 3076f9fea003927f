"""Kill harness: N random SIGKILLs of `opacify run` (the parent or one of its workers), resumed each time.

    python bench/bench_kill.py [--kills 10] [--samples 12] [--workers 2] [--seed 0] [--out DIR] [--no-snapshot]

A tiny recipe (32x24, 1 spp, 2 samples per shard) runs with `--workers W` as a subprocess
(`--progress jsonl`). Once its workers are up, after a random number of rendered samples (0-2, plus
up to 0.8 s) the harness SIGKILLs either the parent (the whole job killed, a preempted node) or one
live worker (a crashing Blender, the OOM killer), chosen at random. A killed parent is rerun with the same
command; a run that lost a worker goes on by itself (and may be killed again). After the N-th
kill one more run finishes undisturbed, and then it must hold that:

- every planned key is in the shard tars exactly once, and nothing else;
- `opacify verify` is clean, the manifest complete with no failures and not marked as being written;
- no staging left, no temporary shard under any name;
- no process any run started is still running (checked in /proc; zombies count as gone), and no
  shard was published more than 1 s after its run's parent was killed (orphaned workers);
- every run that was not killed exited 0 or 1 (1: a sample failed three times in one run, e.g.
  three worker kills on it; the next run retries it).

When a run completes the plan before all N kills happened, that round is checked as above and a
new round starts with `--overwrite`. Prints the kills and the findings; exit code 1 on any problem.
`campaign()` is also what tests/test_hostile_runs.py runs, with 3 kills.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

RECIPE = {
    "name": "kill-harness",
    "seed": 19,
    "samples": 12,
    "samples_per_shard": 2,
    "render": {"width": 32, "height": 24, "samples": 1},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": 0},
}


def process_start(pid: int) -> str | None:
    """Start time of `pid` (clock ticks since boot), None if it is gone or a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] in ("Z", "X") else fields[19]


def descendants(pid: int) -> set[int]:
    """Every live process below `pid` (scanning /proc for parent pids)."""
    parent_of = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent_of[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, parent in parent_of.items() if parent in frontier} - found
        found |= frontier
    return found


def still_running(processes: dict[int, str | None]) -> list[int]:
    """The pids of `processes` (pid -> start ticks) that still run as the same process."""
    return [pid for pid, start in processes.items() if (now := process_start(pid)) and now == start]


class Run:
    """`opacify run ... --progress jsonl` in a subprocess; its JSON events collected as they come."""

    def __init__(self, command: list[str], env: dict | None, cwd: Path | None):
        self.events: list[dict] = []
        self.stderr = tempfile.TemporaryFile(mode="w+")  # a pipe could fill up and block the run
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=self.stderr, text=True, env=env, cwd=cwd)
        self.pid = self.proc.pid
        self.processes: dict[int, str | None] = {self.pid: process_start(self.pid)}  # all it ever had
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._watcher = threading.Thread(target=self._watch, daemon=True)
        self._watcher.start()

    def _watch(self) -> None:
        while self.alive():
            for pid in descendants(self.pid):
                self.processes.setdefault(pid, process_start(pid))
            time.sleep(0.1)

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def work(self) -> int:
        """Samples rendered (or failed) and shards written so far: what a kill interrupts."""
        return sum(e["event"] == "shard" or (e["event"] == "sample" and not e.get("resumed")) for e in self.events)

    def worker_pids(self) -> list[int]:
        return [e["pid"] for e in self.events if e["event"] == "worker"]

    def wait_for_work(self, n: int, timeout: float) -> bool:
        """Until a worker is up and `n` samples/shards are done; False if the run ended first."""
        ready = lambda: self.worker_pids() and self.work() >= n  # noqa: E731
        end = time.time() + timeout
        while time.time() < end and self.alive():
            if ready():
                return True
            time.sleep(0.02)
        return self.alive() and bool(ready())

    def finish(self, timeout: float = 900) -> tuple[int, str]:
        try:
            self.proc.wait(timeout=timeout)
        finally:
            if self.alive():
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=10)
        self.stderr.seek(0)
        return self.proc.returncode, self.stderr.read()


def campaign(
    recipe_path: Path,
    out: Path,
    kills: int,
    *,
    seed: int = 0,
    workers: int = 2,
    env: dict | None = None,
    cwd: Path | None = None,
    log=print,
) -> dict:
    """Kill runs of `recipe_path` into `out` `kills` times at random, resume, check; returns the record
    ({"kills": [...], "runs": n, "rounds": n, "problems": [...]}; no problems = the pipeline held)."""
    rng = random.Random(seed)
    base = [
        sys.executable,
        "-m",
        "generator.cli",
        "run",
        str(recipe_path),
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--progress",
        "jsonl",
    ]
    record = {"kills": [], "runs": 0, "rounds": 1, "problems": []}
    seen: dict[int, str | None] = {}  # every process a run had: none may be left at the end
    overwrite = False
    while len(record["kills"]) < kills:
        run = Run(base + (["--overwrite"] if overwrite else []), env, cwd)
        record["runs"] += 1
        overwrite, done_at = False, 0
        while run.alive() and len(record["kills"]) < kills:
            if not run.wait_for_work(done_at + rng.randint(0, 2), timeout=600):
                break
            time.sleep(rng.uniform(0, 0.8))
            if not run.alive():
                break
            family = {p: process_start(p) for p in descendants(run.pid)}
            live_workers = [p for p in run.worker_pids() if family.get(p)]
            kind = rng.choice(["parent", "worker"]) if live_workers else "parent"
            victim = run.pid if kind == "parent" else rng.choice(live_workers)
            killed_at = time.time()
            os.kill(victim, signal.SIGKILL)
            record["kills"].append({"run": record["runs"], "kind": kind, "pid": victim, "after_work": run.work()})
            log(
                f"kill {len(record['kills'])}/{kills}: run {record['runs']} {kind} pid {victim} "
                f"after {run.work()} samples/shards"
            )
            if kind == "parent":
                run.finish()
                record["problems"] += _orphans(family, out, killed_at)
                break
            done_at = run.work()
        code, err = run.finish()
        seen.update(run.processes)
        if code not in (0, 1, -signal.SIGKILL):
            record["problems"].append(f"run {record['runs']} exited {code}: {err.strip()[-600:]}")
        if code == 0 and _complete(out) and len(record["kills"]) < kills:
            log(f"round {record['rounds']} completed the plan before the kills ran out: checking it, then a new round")
            record["problems"] += check(out, recipe_path, seen, env, cwd)
            record["rounds"] += 1
            overwrite = True
    final = Run(base, env, cwd)
    record["runs"] += 1
    code, err = final.finish()
    seen.update(final.processes)
    if code != 0:
        record["problems"].append(f"the final, undisturbed run exited {code}: {err.strip()[-600:]}")
    record["problems"] += check(out, recipe_path, seen, env, cwd)
    return record


def _complete(out: Path) -> bool:
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return manifest["complete"] and not manifest["failures"]


def _orphans(family: dict[int, str | None], out: Path, killed_at: float, grace: float = 15.0) -> list[str]:
    """The children of a killed parent must go with it, and publish nothing after it."""
    end = time.time() + grace
    while still_running(family) and time.time() < end:
        time.sleep(0.1)
    problems = [f"process {pid} outlived its killed parent by {grace:.0f} s" for pid in still_running(family)]
    for tar in sorted((out / "shards").glob("*.tar")) if (out / "shards").is_dir() else []:
        if tar.stat().st_mtime > killed_at + 1.0:
            problems.append(
                f"{tar.name} was published {tar.stat().st_mtime - killed_at:.1f} s after the parent was killed"
            )
    return problems


def check(out: Path, recipe_path: Path, seen: dict[int, str | None], env, cwd) -> list[str]:
    """What must hold once a run finished undisturbed (see the module docstring)."""
    import yaml

    recipe = yaml.safe_load(Path(recipe_path).read_text())
    planned = [f"s{i:07d}_v000" for i in range(recipe["samples"])]
    problems = []
    keys = []
    for tar in sorted((out / "shards").glob("*")):
        if not tar.name.endswith(".tar") or tar.name.startswith("."):
            problems.append(f"leftover file in shards/: {tar.name}")
            continue
        with tarfile.open(tar) as t:
            keys += sorted({m.name.split(".", 1)[0] for m in t})
    if sorted(keys) != planned:
        twice = sorted({k for k in keys if keys.count(k) > 1})
        problems.append(
            f"keys in the tars differ from the plan: missing {sorted(set(planned) - set(keys))}, "
            f"twice {twice}, unplanned {sorted(set(keys) - set(planned))}"
        )
    verify = subprocess.run(
        [sys.executable, "-m", "generator.cli", "verify", str(out)], capture_output=True, text=True, env=env, cwd=cwd
    )
    if verify.returncode != 0:
        problems.append(f"opacify verify exited {verify.returncode}: {verify.stderr.strip()[-600:]}")
    manifest = json.loads((out / "manifest.json").read_text())
    if not manifest["complete"] or manifest["failures"] or manifest["samples"] != len(planned):
        problems.append(
            f"manifest: complete {manifest['complete']}, {manifest['samples']} samples, "
            f"{len(manifest['failures'])} failures"
        )
    if manifest.get("writing"):
        problems.append("the final manifest still says it is being written")
    if (out / ".opacify" / "staging").exists():
        problems.append(
            "staging left behind: "
            + ", ".join(str(p.relative_to(out)) for p in (out / ".opacify" / "staging").rglob("*"))
        )
    end = time.time() + 10  # a pool's helper processes exit just after their run
    while still_running(seen) and time.time() < end:
        time.sleep(0.1)
    left = still_running(seen)
    if left:
        problems.append(f"processes still running: {left}")
    return problems


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import yaml
    from _snapshot import add_work_args, child_env, prepare_work

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10, help="SIGKILLs in all (default 10)")
    ap.add_argument("--samples", type=int, default=12, help="planned samples (default 12, 2 per shard)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill schedule")
    add_work_args(ap)
    args = ap.parse_args()
    work, code = prepare_work(args, "opacify-kill-")
    recipe_path = work / "recipe.yaml"
    recipe_path.write_text(yaml.safe_dump({**RECIPE, "samples": args.samples}))
    out = work / "dataset"
    t0 = time.time()
    record = campaign(recipe_path, out, args.kills, seed=args.seed, workers=args.workers, env=child_env(code), cwd=code)
    kinds = [k["kind"] for k in record["kills"]]
    print(
        f"{len(kinds)} SIGKILLs ({kinds.count('parent')} parent, {kinds.count('worker')} worker) over "
        f"{record['runs']} runs in {record['rounds']} round(s), {args.samples} samples, {args.workers} workers, "
        f"seed {args.seed}: {time.time() - t0:.0f} s"
    )
    for problem in record["problems"]:
        print("PROBLEM:", problem)
    print(
        "ok: every planned key exactly once, verify clean, no process left"
        if not record["problems"]
        else f"{len(record['problems'])} problem(s)"
    )
    sys.exit(1 if record["problems"] else 0)


if __name__ == "__main__":
    main()
