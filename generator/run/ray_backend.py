"""The Ray backend: the deterministic shard plan executed by long-lived Ray actors.

Each actor holds one `Worker`, built from the run's `WorkerSpec` (one renderer, created once, or
every `recycle_after` renders), and renders whole shards into the shared dataset folder (or the shared staging folder
of an fsspec URL it publishes to), exactly as a process-pool worker does; the driver only hands out
shards and collects progress. An actor that dies (node lost, SIGKILL, Blender abort) fails its
call with RayActorError: the sample it was rendering is charged one attempt (its in-flight
marker carries the actor's pid and the driver's run id; the driver lives, so it is a crash), a
fresh actor replaces it and the shard is resubmitted; staged samples are reused. When the driver
itself dies, Ray ends its actors, and the next run drops their markers (no crash). Ray is optional:
nothing else in `generator` imports this module.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

from generator.dataset.staging import Staging
from generator.recipe import Recipe
from generator.run.worker import WorkerSpec

MAX_IDLE_REPLACEMENTS = 3  # actors lost in a row, without any sample rendered, before giving up


class ShardActor:
    """One renderer per actor; `run_shard` renders a whole shard and returns its record."""

    def __init__(self, spec: WorkerSpec, queue):
        self.queue = queue
        self.worker = spec.build()

    def pid(self) -> int:
        return os.getpid()

    def run_shard(self, shard) -> dict:
        return self.worker.run_shard(shard, self.queue.put)


def run_ray(
    recipe: Recipe,
    spec: WorkerSpec,
    workers: int,
    todo,
    on_event,
    *,
    address: str | None = None,
    num_cpus_per_worker: float | None = None,
    num_gpus_per_worker: float | None = None,
) -> None:
    """`spec.root`: the dataset (or staging) folder, at the same path on every node; `spec.publish`: an
    fsspec URL each actor uploads its finished shards to; `spec.run_id`: the driver's identity, in the
    actors' in-flight markers. `workers` 0: as many as the cluster's CPUs hold."""
    try:
        import ray  # noqa: PLC0415 - ray is optional (the ray extra)
        from ray.util.queue import Queue  # noqa: PLC0415 - ray is optional (the ray extra)
    except ImportError as err:
        raise RuntimeError("--backend ray needs Ray: pip install 'opacify[ray]'") from err

    started = not ray.is_initialized()
    if started:  # else: the caller's ray.init() (tests, notebooks) is used as it is
        ray.init(address=address or os.environ.get("RAY_ADDRESS"), include_dashboard=False, log_to_driver=True)
    try:
        cpus, gpus = num_cpus_per_worker or 1, num_gpus_per_worker or 0
        if not workers:
            workers = max(1, int(ray.cluster_resources().get("CPU", 1) // cpus))
        threads = recipe.render.threads or max(1, int(cpus))  # an actor's Cycles threads: the CPUs it holds
        spec = replace(spec, root=str(Path(spec.root).resolve()), threads=threads)
        remote = ray.remote(ShardActor).options(num_cpus=cpus, num_gpus=gpus, max_restarts=0, max_task_retries=0)
        _run_actors(ray, Queue(actor_options={"num_cpus": 0}), remote, spec, min(workers, len(todo)), todo, on_event)
    finally:
        if started:
            ray.shutdown()


def _run_actors(ray, queue, remote, spec: WorkerSpec, workers: int, todo, on_event) -> None:
    """`workers` actors of `remote` (the ShardActor class) render `todo`; a dead one is replaced."""
    out = Path(spec.root)

    def new_actor():
        actor = remote.remote(spec, queue)
        return actor, actor.pid.remote()

    remaining = {p.name: p for p in todo}
    idle_losses, rendered = 0, {"n": 0}

    def drain() -> None:
        while not queue.empty():
            for event in queue.get_nowait_batch(queue.qsize()):
                rendered["n"] += event["event"] in ("sample", "shard")
                on_event(event)

    actors = [new_actor() for _ in range(workers)]
    free = list(actors)
    running: dict = {}  # ObjectRef -> (actor, pid ref, shard)
    backlog = list(todo)
    try:
        while backlog or running:
            while free and backlog:
                actor, pid_ref = free.pop()
                shard = backlog.pop(0)
                running[actor.run_shard.remote(shard)] = (actor, pid_ref, shard)
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.2)
            drain()
            for ref in ready:
                actor, pid_ref, shard = running.pop(ref)
                try:
                    ray.get(ref)
                except ray.exceptions.RayActorError as err:
                    before = rendered["n"]
                    charged = _charge_crash(out, shard, pid_ref, err, spec.run_id)
                    drain()
                    idle_losses = 0 if charged or rendered["n"] > before else idle_losses + 1
                    on_event(
                        {
                            "event": "workers_lost",
                            "exitcodes": {"ray actor": str(err).splitlines()[0]},
                            "crashed_samples": charged,
                            "resubmitting": [shard.name],
                        }
                    )
                    if idle_losses >= MAX_IDLE_REPLACEMENTS:
                        raise RuntimeError(
                            f"Ray actors died {idle_losses} times in a row without rendering a sample: {err}"
                        ) from err
                    backlog.insert(0, shard)
                    free.append(new_actor())
                    continue
                remaining.pop(shard.name, None)
                idle_losses = 0
                free.append((actor, pid_ref))
        time.sleep(0.05)
        drain()
    finally:
        for actor, _ in free:
            ray.kill(actor)
        for actor, _, _ in running.values():
            ray.kill(actor)
        ray.kill(queue.actor)


def _charge_crash(out: Path, shard, pid_ref, err, run_id: dict) -> list[str]:
    """The in-flight sample of the dead actor used one attempt: the driver lives, so this is a crash
    (markers of earlier runs, whose driver died too, were dropped when this run started)."""
    import ray  # noqa: PLC0415 - ray is optional (the ray extra)

    try:
        pid = ray.get(pid_ref, timeout=5)
    except Exception:  # noqa: BLE001 - the actor died before it could answer
        pid = None
    staging, charged = Staging(out, shard), []
    for marker in staging.inflight():
        if pid is not None and marker["pid"] != pid:  # another actor's sample: that actor lives
            continue
        why = (
            f"Ray actor (pid {marker['pid']}) died while rendering (attempt {marker['attempt'] + 1}): "
            f"{str(err).splitlines()[0]}"
        )
        if staging.charge_crash(marker, why, run_id):
            charged.append(marker["key"])
    return charged
