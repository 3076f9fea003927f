"""Run a recipe into a dataset folder: plan -> workers (one long-lived renderer each) -> shards.

The renderer is chosen by name and imported inside the worker, so this module stays bpy-free.
One module on purpose: `run()`, the live manifest and the process pool that only `run()` drives;
the worker (run/worker.py), the output guard (run/output.py) and the encoder (dataset/encode.py) live
apart.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing.managers import SyncManager
from pathlib import Path

from generator.dataset import lock
from generator.dataset.manifest import write_manifest
from generator.dataset.members import recipe_member_cap
from generator.dataset.plan import ShardPlan, select_shards, shard_plans
from generator.dataset.staging import Staging
from generator.dataset.target import Target
from generator.recipe import Recipe
from generator.run.output import _output, prepare_output, stored_recipe_state, with_added_outputs
from generator.run.worker import (
    ORPHAN_EXIT,
    Progress,
    Worker,
    WorkerSpec,
    _emit,
    check_environments,
    check_inpainter,
    check_polarization,
    check_tone,
)

MANAGER_LOST_EXIT = 76  # a pool worker that found the run's manager process (its event queue) gone
IPC_ERRORS = (OSError, EOFError)  # what a proxy of a dead manager raises: BrokenPipe, ConnectionRefused/Reset, EOF


class ManagerLost(RuntimeError):
    """The run's multiprocessing manager (the workers' event queue and stop flag) died: the pool cannot
    go on. Finished and staged samples are kept; the same command resumes."""

    def __init__(self):
        super().__init__("the run's manager process died; run the same command again (finished samples are kept)")


class StopRequested(KeyboardInterrupt):
    """Stop after the current sample (the CLI's first Ctrl-C); a plain KeyboardInterrupt stops at once."""


@dataclass
class RunSummary:
    out: Path | str  # the folder, or the fsspec URL
    planned: int
    rendered: int = 0
    resumed: int = 0
    failed: int = 0
    shards: int = 0
    seconds: float = 0.0
    failures: list = field(default_factory=list)


# -- process pool ---------------------------------------------------------------------------
_WORKER: Worker | None = None
_QUEUE = None
_STOP = None
_PARENT_PID: int | None = None
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _init_worker(spec: WorkerSpec, queue, stop, parent_pid: int | None = None) -> None:
    global _WORKER, _QUEUE, _STOP
    _die_with_parent(parent_pid)
    # Ctrl-C in a terminal signals the whole process group: only the parent handles it (stop after
    # the current sample, cli.console.StopOnSigint) and tells the workers through `stop`.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A parent that already imported bpy has bpy's scripts/modules on sys.path (spawn copies it):
    # there `import bpy` would find the pure-Python bpy package instead of the bpy module.
    sys.path[:] = [p for p in sys.path if not ("/bpy/" in p.replace(os.sep, "/") and "/scripts" in p)]
    _QUEUE, _STOP = queue, stop
    _WORKER = spec.build(alive=None if parent_pid is None else _parent_alive)
    _report({"event": "worker", "pid": os.getpid()})


def _die_with_parent(parent_pid: int | None) -> None:
    """A pool process (worker or the queue's manager) dies with the run: `kill -9` of `opacify run`
    must not leave renderers running that publish shards into a folder the next run owns. Linux:
    the kernel sends SIGKILL when the parent dies (prctl PR_SET_PDEATHSIG); everywhere, Worker checks
    the parent before each write (_exit_if_orphaned). Exits now if the parent is gone already."""
    global _PARENT_PID
    if parent_pid is None:
        return
    _PARENT_PID = parent_pid
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the checks before each write remain
        pass
    if not _parent_alive():
        os._exit(ORPHAN_EXIT)


def _parent_alive() -> bool:
    return os.getppid() == _PARENT_PID


def _run_shard_in_worker(shard: ShardPlan) -> dict:
    _check_stop()
    return _WORKER.run_shard(shard, _report)


def _report(event: dict) -> None:
    try:
        _QUEUE.put(event)
    except IPC_ERRORS:  # the manager is gone: the parent says so, once; a worker leaves quietly
        os._exit(MANAGER_LOST_EXIT)
    _check_stop()


def _check_stop() -> None:
    try:
        stopped = _STOP.is_set()
    except IPC_ERRORS:
        os._exit(MANAGER_LOST_EXIT)
    if stopped:  # the parent was interrupted: stop between samples, as a single process does
        raise KeyboardInterrupt


def run(  # noqa: PLR0913 - keyword-only, one per `opacify run` option
    recipe: Recipe,
    out: Path,
    *,
    workers: int = 1,
    shard: int | None = None,
    num_shards: int | None = None,
    overwrite: bool = False,
    renderer: str = "cycles",
    progress: Progress | None = None,
    backend: str = "process",
    ray_options: dict | None = None,
    staging: Path | None = None,
    recycle_after: int = 0,
    keep_failed: bool = False,
) -> RunSummary:
    """Render every planned sample not yet in `out`; returns what happened.

    backend "process" (default): `workers` processes on this machine (1 = in this process);
    "ray": long-lived Ray actors (generator.run.ray_backend.run_ray; `ray_options` = address,
    num_cpus_per_worker, num_gpus_per_worker). Both run the same deterministic shard plan.
    `out` is a folder or an fsspec URL (str, e.g. "s3://bucket/prefix"): then samples are staged in
    `staging` (default generator.dataset.target.default_staging(out)) and finished shards published to the URL
    (generator.dataset.target). `recycle_after` N > 0: every worker re-creates its renderer after N renders.
    Samples that failed in earlier runs are rendered again unless `keep_failed`.

    The run holds the folder's lock (generator.dataset.lock.DatasetLock; DatasetLocked if another writer
    has it) and keeps manifest.json true while it writes: at the start, after each shard, at the end."""
    if backend not in ("process", "ray"):
        raise ValueError(f"unknown backend {backend!r}; allowed: process, ray")
    root, target = _output(out, staging, workers, backend)
    t0 = time.perf_counter()
    if not overwrite:  # (read again under the lock) the recipe `opacify add` extended, for the checks
        recipe = with_added_outputs(recipe, stored_recipe_state(target))
    check_polarization(recipe)
    check_inpainter(recipe)
    check_environments(recipe)
    check_tone(recipe)
    with lock.DatasetLock(root, "opacify run", shard, num_shards) as held:
        recipe = prepare_output(recipe, target, overwrite, staging=root)
        summary = RunSummary(out=target.folder or target.url, planned=0)
        _run_locked(
            recipe,
            root,
            target,
            summary,
            held.me,
            keep_failed,
            progress,
            dict(
                workers=workers,
                shard=shard,
                num_shards=num_shards,
                renderer=renderer,
                backend=backend,
                ray_options=ray_options,
                recycle_after=recycle_after,
            ),
        )
    summary.seconds = time.perf_counter() - t0
    return summary


def _run_locked(
    recipe, root, target, summary: RunSummary, run_id: dict, keep_failed: bool, progress, how: dict
) -> None:
    plans = shard_plans(recipe)
    mine = select_shards(plans, how["shard"], how["num_shards"])
    crashed = []  # samples an earlier single-process run died on (Staging.forget_earlier_runs)
    for p in mine:  # no earlier run lives (we hold the lock): its pool workers' markers are no crashes
        staging = Staging(root, p)
        crashed += staging.crashed_in_the_run()
        staging.forget_earlier_runs(keep_failed)
    if crashed:
        _emit(progress, {"event": "earlier_crash", "keys": crashed, "attempts": recipe.retries + 1})
    manifest = _LiveManifest(root, target, recipe, plans, run_id)
    todo = [p for p in mine if _needs_work(manifest.records[p.name], keep_failed)]
    for p in todo:  # not listed while it is (re)written: readers use only what the manifest lists
        manifest.records[p.name] = None
    manifest.publish(writing=True)
    summary.planned = sum(len(p.indices) for p in mine)
    _emit(
        progress,
        {"event": "start", "planned": summary.planned, "done": summary.planned - sum(len(p.indices) for p in todo)},
    )

    seen: set[str] = set()

    def on_event(event: dict) -> None:
        if event["event"] == "sample":
            if event["key"] in seen:  # a shard resubmitted after a lost worker re-reports its staged samples
                return
            seen.add(event["key"])
            summary.resumed += bool(event.get("resumed"))
            summary.failed += bool(event.get("failed"))
            summary.rendered += not event.get("resumed") and not event.get("failed")
        elif event["event"] == "shard":
            manifest.shard_done(event["name"])
        _emit(progress, event)

    publish = None if target.local else target.url
    spec = WorkerSpec(recipe.model_dump_json(), str(root), how["renderer"], 0, publish, how["recycle_after"], run_id)
    try:
        _render(recipe, spec, how, todo, on_event)
    except BaseException:  # storage error, Ctrl-C: the manifest lists what is finished, not "writing"
        manifest.publish_if_possible()
        raise
    final = manifest.publish(writing=False, reread=True)
    summary.shards = len(final["shards"])
    summary.failures = final["failures"]


def _render(recipe: Recipe, spec: WorkerSpec, how: dict, todo, on_event) -> None:
    if not todo:
        return
    if how["backend"] == "ray":
        from generator.run.ray_backend import run_ray  # noqa: PLC0415 - the Ray backend (the ray extra) loads only for --backend ray

        run_ray(recipe, spec, how["workers"], todo, on_event, **(how["ray_options"] or {}))
    elif how["workers"] <= 1:
        worker = spec.build()
        try:
            for p in todo:
                worker.run_shard(p, on_event)
        finally:
            worker.close()
    else:  # the recipe's threads, else the machine's cores shared out
        threads = recipe.render.threads or max(1, (os.cpu_count() or 1) // how["workers"])
        _run_pool(replace(spec, threads=threads), how["workers"], todo, on_event)


def _needs_work(record: dict | None, keep_failed: bool) -> bool:
    """A shard is rendered when it is not finished, or (unless --keep-failed) has failed samples:
    those are rendered again, its other samples re-staged from its tar."""
    return record is None or (bool(record["failures"]) and not keep_failed)


class _LiveManifest:
    """manifest.json kept true during a run: written (atomically) at the start, after every finished
    shard and at the end. While the run goes on it says `"writing": true` and names the writer."""

    def __init__(self, root: Path, target: Target, recipe: Recipe, plans, run_id: dict):
        self.root, self.target, self.recipe, self.plans, self.run_id = root, target, recipe, plans, run_id
        self.records = self._read(plans, recipe_member_cap(recipe))  # at the start, each tar's entries too

    def _read(self, plans, cap: int | None = None) -> dict[str, dict | None]:
        found = self.target.records(plans, cap)
        return {p.name: r for p, r in zip(plans, found, strict=True)}

    def shard_done(self, tar_name: str) -> None:
        plan = next((p for p in self.plans if f"{p.name}.tar" == tar_name), None)
        if plan is not None:
            self.records.update(self._read([plan]))
            self.publish(writing=True)

    def publish(self, writing: bool, reread: bool = False) -> dict:
        if reread:  # the final manifest: every shard's record as it is now (other SLURM jobs' too)
            self.records = self._read(self.plans)
        extra = {"writing": True, "writer": self.run_id} if writing else None
        manifest = write_manifest(
            self.root, self.recipe, self.plans, extra, records=[self.records[p.name] for p in self.plans]
        )
        self.target.publish(self.root, "manifest.json")
        return manifest

    def publish_if_possible(self) -> None:
        """The manifest of a run that stops on an error: best effort (the disk may be what failed)."""
        try:
            self.publish(writing=False)
        except OSError:
            pass


MAX_IDLE_RESTARTS = 3  # pool restarts in a row that render nothing before the run gives up


def _run_pool(spec: WorkerSpec, workers: int, todo, on_event) -> None:
    """Shards over a process pool. A worker that dies (SIGKILL, OOM, Blender abort) breaks the pool
    (BrokenProcessPool): the pool is restarted and the unfinished shards resubmitted; their staged
    samples are reused and the sample the dead process was rendering uses up one attempt."""
    ctx = mp.get_context("spawn")  # fork after bpy/OpenMP is unsafe; each worker imports bpy once
    manager = SyncManager(ctx=ctx)
    manager.start(_die_with_parent, (os.getpid(),))  # the queue's server process dies with the run too
    queue, stop = manager.Queue(), manager.Event()
    initargs, out = (spec, queue, stop, os.getpid()), Path(spec.root)
    remaining = {p.name: p for p in todo}
    idle = 0
    progress = {"n": 0}

    def counted(event: dict) -> None:
        progress["n"] += event["event"] in ("sample", "shard")
        on_event(event)

    try:
        while remaining:
            before, n = progress["n"], min(workers, len(remaining))
            try:
                exitcodes = _pool_pass(ctx, n, initargs, queue, remaining, counted, stop, out)
            except IPC_ERRORS as err:
                if _alive(manager):
                    raise
                raise ManagerLost() from err
            if not _alive(manager):
                raise ManagerLost()
            if exitcodes is None:
                return
            crashed = _account_crashes(out, remaining.values(), exitcodes, spec.run_id)
            on_event(
                {
                    "event": "workers_lost",
                    "exitcodes": exitcodes,
                    "crashed_samples": crashed,
                    "resubmitting": sorted(remaining),
                }
            )
            idle = 0 if progress["n"] > before or crashed else idle + 1
            if idle >= MAX_IDLE_RESTARTS:
                raise RuntimeError(
                    f"worker processes died {idle} times in a row without rendering a sample "
                    f"(exit codes {exitcodes}); see the worker output above"
                )
    finally:
        if _alive(manager):
            manager.shutdown()


def _alive(manager) -> bool:
    process = getattr(manager, "_process", None)
    return process is not None and process.is_alive()


def _pool_pass(ctx, workers, initargs, queue, remaining, on_event, stop, out) -> dict | None:
    """One process pool over the remaining shards; None when all finished, else the workers' exit codes."""
    procs, broken = {}, False
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=initargs)
    try:
        futures = {pool.submit(_run_shard_in_worker, p): p.name for p in remaining.values()}
        pending = set(futures)
        while pending and not broken:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            procs.update(getattr(pool, "_processes", None) or {})  # pid -> Process, for exit codes
            _drain(queue, on_event)
            for future in done:
                try:
                    future.result()
                except BrokenProcessPool:
                    broken = True
                else:
                    remaining.pop(futures[future])
    except KeyboardInterrupt as interrupt:
        try:
            if isinstance(interrupt, StopRequested):  # the first Ctrl-C: finish the current samples
                _stop_workers(pool, stop)
            else:
                _terminate_workers(pool, out, remaining.values())
        except KeyboardInterrupt:  # the second one, however soon it comes (even before stop is set)
            _terminate_workers(pool, out, remaining.values())
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    _drain(queue, on_event)
    if not broken:
        return None
    return {pid: proc.exitcode for pid, proc in procs.items()}


def _stop_workers(pool, stop) -> None:
    """The workers finish the sample they are rendering, then stop (a KeyboardInterrupt meanwhile,
    the second Ctrl-C, propagates: the caller stops them at once)."""
    stop.set()  # a round trip to the manager process: a second Ctrl-C can land here
    pool.shutdown(wait=True, cancel_futures=True)


def _terminate_workers(pool, out, plans) -> None:
    """SIGTERM every worker now. As when the pool stops a worker itself, the samples they were
    rendering use no attempt: their in-flight markers are dropped."""
    procs = dict(getattr(pool, "_processes", None) or {})
    for proc in procs.values():
        proc.terminate()
    for proc in procs.values():
        proc.join(timeout=10)
    for plan in plans:
        staging = Staging(out, plan)
        for marker in staging.inflight():
            if marker["pid"] in procs:
                staging.end(marker["key"])


def _drain(queue, on_event) -> None:
    while not queue.empty():
        on_event(queue.get())


def _account_crashes(out, plans, exitcodes: dict, run_id: dict) -> list[str]:
    """After a pool broke (this run, the parent, lives on): the sample a dead worker was rendering
    used one attempt; samples of workers the pool itself stopped (SIGTERM) did not. Returns the keys
    charged with a crash."""
    charged = []
    for plan in plans:
        staging = Staging(out, plan)
        for marker in staging.inflight():
            code = exitcodes.get(marker["pid"])
            how = (
                f"signal {signal.Signals(-code).name}"
                if code is not None and code < 0 and -code in signal.valid_signals()
                else f"exit code {code}"
            )
            why = (
                None
                if code == -signal.SIGTERM
                else (
                    f"renderer process {marker['pid']} died with {how} while "
                    f"rendering (attempt {marker['attempt'] + 1})"
                )
            )
            if staging.charge_crash(marker, why, run_id):
                charged.append(marker["key"])
    return charged
