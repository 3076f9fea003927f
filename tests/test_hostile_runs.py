"""Killed jobs are no crashes, failed samples are retried, workers die
with their parent, one writer per folder, readers see only what the manifest lists, `opacify add`
then `run` resumes; and a small run of the kill harness (bench/bench_kill.py)."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from generator.cli import main
from generator.dataset import lock
from generator.dataset.layout import STATE
from generator.dataset.manifest import read_manifest, recipe_fingerprint, write_recipe_state
from generator.dataset.plan import ShardPlan
from generator.dataset.reader import read_samples
from generator.dataset.shards import read_tar_samples, sample_digest, tar_bytes
from generator.dataset.staging import Staging
from generator.dataset.verify import verify
from generator.recipe import recipe_from_dict
from generator.run import output, pipeline

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_kill
from test_faults import fake_dataset, fake_recipe

TINY = {
    "name": "hostile",
    "seed": 19,
    "samples": 4,
    "samples_per_shard": 2,
    "render": {"width": 32, "height": 24, "samples": 1},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": 0},
}


def write_recipe(tmp_path, **extra) -> Path:
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump({**TINY, **extra}))
    return path


def keys_of(n: int) -> list[str]:
    return [f"s{i:07d}_v000" for i in range(n)]


def run_cli(*args, env=None, cwd=None) -> bench_kill.Run:
    return bench_kill.Run(
        [sys.executable, "-m", "generator.cli", "run", *map(str, args), "--progress", "jsonl"],
        {**os.environ, **(env or {})},
        cwd,
    )


def wait_until(predicate, timeout=240.0) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


# -------------------------------------------------------------------------- one writer per folder


def hold_lock(root: Path, *extra: str) -> subprocess.Popen:
    """Another process holding the folder's lock (as a running `opacify run` does) until killed."""
    code = (
        "import sys, time; from generator.dataset.lock import DatasetLock; "
        f"l = DatasetLock({str(root)!r}, 'opacify run', *[int(a) for a in sys.argv[1:]]).__enter__(); "
        "print('held', flush=True); time.sleep(600)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, *extra], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.slow
def test_second_writer_is_refused_at_once(tmp_path, capsys):
    # a second `run` (or `add`) on a folder another writer holds exits 2 at once,
    # naming the holder; nothing is rendered or changed
    fake_dataset(tmp_path / "ds")
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump(fake_recipe().model_dump(mode="json")))
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "ds").rglob("*") if p.name != "lock")
    holder = hold_lock(tmp_path / "ds")
    try:
        capsys.readouterr()
        t0 = time.time()
        assert main(["run", str(recipe), "--out", str(tmp_path / "ds")]) == 2
        assert main(["add", str(tmp_path / "ds"), "--outputs", "plane_distance"]) == 2
        assert time.time() - t0 < 10
        err = capsys.readouterr().err
        assert err.count(f"pid {holder.pid}") == 2 and "being written by another opacify process" in err
        assert "Traceback" not in err
        assert lock.writer(tmp_path / "ds")["pid"] == holder.pid
    finally:
        holder.kill()
        holder.wait()
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "ds").rglob("*") if p.name != "lock") == before
    # the kernel dropped the dead holder's lock: free again, though its file still names it
    assert lock.writer(tmp_path / "ds") is None
    with lock.DatasetLock(tmp_path / "ds", "opacify run"):
        pass


@pytest.mark.slow
def test_shard_jobs_share_the_folder_a_whole_run_does_not(tmp_path):
    # a SLURM array's jobs (--shard I --num-shards N) write one folder side by side
    job0 = hold_lock(tmp_path, "0", "2")
    try:
        with lock.DatasetLock(tmp_path, "opacify run", 1, 2):  # another job of the array
            pass
        with pytest.raises(lock.DatasetLocked, match=f"pid {job0.pid}"):  # the same job twice
            with lock.DatasetLock(tmp_path, "opacify run", 0, 2):
                pass
        with pytest.raises(lock.DatasetLocked, match=f"pid {job0.pid}"):  # the whole plan
            with lock.DatasetLock(tmp_path, "opacify run"):
                pass
        assert lock.writer(tmp_path)["pid"] == job0.pid
    finally:
        job0.kill()
        job0.wait()


def test_lock_file_without_flock_is_stale_when_its_pid_is_dead(tmp_path, monkeypatch):
    # where flock is not supported the lock file is the lock; a dead holder's is stale
    def no_flock(f, mode):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    state = tmp_path / STATE
    state.mkdir()
    (state / "lock.pid").write_text(json.dumps({**lock.this_process("opacify run"), "pid": dead.pid}))
    with lock.DatasetLock(tmp_path, "opacify run"):  # stale: taken over
        assert json.loads((state / "lock.pid").read_text())["pid"] == os.getpid()
        with pytest.raises(lock.DatasetLocked, match=f"pid {os.getpid()}"):  # a live holder: refused
            with lock.DatasetLock(tmp_path, "opacify add"):
                pass
    assert not (state / "lock.pid").exists()


# ------------------------------------------------------- killed jobs are no crashes; failures retried


def test_staging_forgets_earlier_runs():
    # a new run drops earlier runs' in-flight markers (not crashes) and, unless
    # --keep-failed, their failures and crash records
    import tempfile

    root = Path(tempfile.mkdtemp())
    staging = Staging(root, ShardPlan("train", 0, (0, 1, 2)))
    staging.begin("s0000000_v000", 0, {"pid": 1, "host": "h", "start": "1"})
    staging.fail("s0000001_v000", {"key": "s0000001_v000", "errors": ["boom"]})
    run = lock.this_process("opacify run")
    staging.begin("s0000002_v000", 2, run)
    (marker,) = [m for m in staging.inflight() if m["key"] == "s0000002_v000"]
    assert staging.charge_crash(marker, "renderer process died", run)  # this run's: a crash
    assert staging.forget_earlier_runs(keep_failed=True) == ["s0000000_v000"]  # s2's went with charge_crash
    assert staging.inflight() == []
    assert staging.done("s0000001_v000") and len(staging.crashes("s0000002_v000")) == 1
    assert staging.forget_earlier_runs() == []
    assert staging.crashes("s0000002_v000") == [] and not staging.done("s0000001_v000")


def test_charge_crash_charges_only_this_runs_markers(tmp_path):
    # the one crash accounting (pool, Worker, Ray): a dead worker of this run used an attempt; an
    # earlier run's marker, or a worker this run stopped itself, did not
    staging = Staging(tmp_path, ShardPlan("train", 0, (0, 1, 2)))
    run, earlier = lock.this_process("opacify run"), {"pid": 1, "host": "h", "start": "1"}
    for key, attempt, owner in [("s0000000_v000", 0, run), ("s0000001_v000", 1, earlier), ("s0000002_v000", 2, run)]:
        staging.begin(key, attempt, owner)
    mine, theirs, stopped = staging.inflight()
    assert staging.charge_crash(mine, "renderer process 7 died", run)
    assert not staging.charge_crash(theirs, "renderer process 7 died", run)
    assert not staging.charge_crash(stopped, None, run)
    assert staging.inflight() == []
    assert staging.crashes("s0000000_v000") == [{"error": "renderer process 7 died"}]
    assert staging.crashes("s0000001_v000") == staging.crashes("s0000002_v000") == []


@pytest.mark.render
def test_three_killed_jobs_are_no_crashes(tmp_path):
    # the whole job SIGKILLed three times while the same sample renders (a preempted cluster job):
    # the fourth run renders it; a killed job is no crash, so the sample is not failed for good
    recipe, out = write_recipe(tmp_path, samples=2, retries=2), tmp_path / "out"
    marker = out / STATE / "staging" / "train-000000" / "s0000001_v000.inflight.json"

    def rendering_it(run) -> bool:  # this run's marker, not the one the killed run before it left
        try:
            return json.loads(marker.read_text())["pid"] == run.pid
        except (OSError, ValueError):
            return False

    for attempt in range(3):
        run = run_cli(recipe, "--out", out)
        assert wait_until(lambda run=run: rendering_it(run) or not run.alive()), run.finish()
        assert run.alive(), f"run {attempt} ended before the kill: {run.finish()}"
        os.kill(run.pid, signal.SIGKILL)
        assert run.finish()[0] == -signal.SIGKILL
    code, err = run_cli(recipe, "--out", out).finish()
    assert code == 0, err
    manifest = read_manifest(out)
    assert manifest["complete"] and manifest["failures"] == [] and "writing" not in manifest
    assert [s["__key__"] for s in read_samples(out)] == keys_of(2)


@pytest.mark.render
def test_rerun_retries_failed_samples_unless_keep_failed(tmp_path, capsys):
    # a sample recorded as failed in a written shard is rendered again by the next
    # run (its shard's other samples come back from the tar, untouched); --keep-failed keeps it failed
    out = tmp_path / "ds"
    recipe, _ = fake_dataset(out, recipe=fake_recipe(render={"width": 16, "height": 12, "samples": 1}), fail={4})
    recipe_path = tmp_path / "r.yaml"
    recipe_path.write_text(yaml.safe_dump(recipe.model_dump(mode="json")))
    kept = {s["__key__"]: sample_digest(s) for s in read_samples(out)}

    assert main(["run", str(recipe_path), "--out", str(out), "--keep-failed"]) == 1
    assert "0 rendered" in capsys.readouterr().err
    assert [f["key"] for f in read_manifest(out)["failures"]] == ["s0000004_v000"]

    summary = pipeline.run(recipe, out)
    assert (summary.rendered, summary.resumed, summary.failed) == (1, 2, 0)  # shard 1 only: s3, s5 from the tar
    manifest = read_manifest(out)
    assert manifest["complete"] and manifest["failures"] == [] and manifest["samples"] == 6
    samples = {s["__key__"]: s for s in read_samples(out)}
    assert sorted(samples) == keys_of(6)
    assert {k: sample_digest(samples[k]) for k in kept} == kept  # not re-rendered
    assert verify(out) == []


# ------------------------------------------------------------------------- workers die with the parent


@pytest.mark.render
def test_killed_parent_takes_its_workers_along(tmp_path, capsys):
    # kill -9 of the parent of --workers 2: every child process is gone within
    # seconds and publishes nothing after it; a second run meanwhile is refused at once
    recipe, out = write_recipe(tmp_path, samples=8), tmp_path / "out"
    run = run_cli(recipe, "--out", out, "--workers", 2)
    assert wait_until(lambda: len(run.worker_pids()) == 2 and run.work() >= 1 or not run.alive()), run.finish()
    assert run.alive(), run.finish()

    capsys.readouterr()
    assert main(["run", str(recipe), "--out", str(out)]) == 2  # one writer per folder, with a real run holding it
    assert f"pid {run.pid}" in capsys.readouterr().err

    family = {pid: bench_kill.process_start(pid) for pid in bench_kill.descendants(run.pid)}
    assert set(run.worker_pids()) <= set(family)
    killed_at = time.time()
    os.kill(run.pid, signal.SIGKILL)
    run.finish()
    assert wait_until(lambda: not bench_kill.still_running(family), timeout=10), bench_kill.still_running(family)
    time.sleep(2)  # an orphaned worker would publish its shard seconds later
    late = (
        [p.name for p in (out / "shards").glob("*.tar") if p.stat().st_mtime > killed_at + 0.5]
        if (out / "shards").exists()
        else []
    )
    assert late == []

    code, err = run_cli(recipe, "--out", out, "--workers", 2).finish()
    assert code == 0, err
    assert [s["__key__"] for s in read_samples(out)] == keys_of(8)
    assert verify(out) == []


# ----------------------------------------------------------- readers see only what the manifest lists


def test_read_samples_yields_only_manifest_keys(tmp_path):
    # a tar rewritten with more samples than its manifest entry lists (a run
    # growing the dataset) yields only the listed ones
    fake_dataset(tmp_path)
    path = tmp_path / "shards" / "train-000001.tar"
    samples = read_tar_samples(path)
    extra = {**samples[0], "__key__": "s0000006_v000"}
    path.write_bytes(tar_bytes([*samples, extra]))
    assert [s["__key__"] for s in read_samples(tmp_path)] == keys_of(6)


@pytest.mark.render
def test_manifest_tells_the_truth_while_a_run_grows_the_dataset(tmp_path):
    # while a run grows a dataset, manifest.json (atomically rewritten at the start
    # and after each shard) says it is being written, `info` says so, and verify / read_samples agree
    from rich.console import Console

    from generator.cli.commands import _print_info, dataset_info

    recipe, out = recipe_from_dict({**TINY, "samples": 3}), tmp_path / "out"
    assert pipeline.run(recipe, out).rendered == 3
    seen = {}

    def check(event):
        if event["event"] not in ("start", "shard"):
            return
        manifest = read_manifest(out)
        console = Console(record=True, width=200)
        _print_info(out, console)
        listed = [k for s in manifest["shards"] for k in s["keys"]]
        seen[event.get("name", "start")] = manifest
        assert manifest["writing"] is True and manifest["writer"]["pid"] == os.getpid()
        assert manifest["planned_samples"] == 4
        assert dataset_info(out)["writing"]["pid"] == os.getpid()
        assert "being written by opacify run" in console.export_text()
        assert verify(out) == []
        assert [s["__key__"] for s in read_samples(out)] == listed

    pipeline.run(recipe_from_dict({**TINY, "samples": 4}), out, progress=check)
    assert [s["name"] for s in seen["start"]["shards"]] == ["train-000000.tar"]  # shard 1 is being rewritten
    assert not seen["start"]["complete"] and seen["start"]["samples"] == 2
    assert seen["train-000001.tar"]["samples"] == 4
    final = read_manifest(out)
    assert final["complete"] and "writing" not in final and dataset_info(out)["writing"] is None
    assert verify(out) == []


# ------------------------------------------------------------ run after add; the rate of a resume


def test_run_accepts_the_outputs_opacify_add_added(tmp_path):
    # `opacify add` extends .opacify/recipe.json; the original recipe resumes it
    recipe = recipe_from_dict({**TINY})
    output.prepare_output(recipe, tmp_path, overwrite=False)
    added = recipe.model_copy(update={"outputs": [*recipe.outputs, "plane_distance"]})
    write_recipe_state(tmp_path, added)  # what augment.add_outputs writes
    resumed = output.prepare_output(recipe, tmp_path, overwrite=False)
    assert "plane_distance" in resumed.outputs
    assert recipe_fingerprint(resumed) == recipe_fingerprint(added)


def test_refusal_names_the_difference_and_the_way_out(tmp_path):
    # the advice is not always --overwrite (which would delete added modalities)
    recipe = recipe_from_dict({**TINY})
    output.prepare_output(recipe, tmp_path, overwrite=False)
    wider = recipe.with_overrides(render={"width": 64})
    with pytest.raises(output.DatasetExistsError, match=r"render\.width: 32 -> 64.*--overwrite"):
        output.prepare_output(wider, tmp_path, overwrite=False)
    more = recipe.model_copy(update={"outputs": [*recipe.outputs, "plane_distance"]})
    with pytest.raises(output.DatasetExistsError, match="opacify add .* --outputs plane_distance") as info:
        output.prepare_output(more, tmp_path, overwrite=False)
    assert "--overwrite" not in str(info.value)


@pytest.mark.render
def test_add_then_rerun_and_grow(tmp_path, capsys):
    # after `opacify add`, the original command resumes (nothing to do) and a
    # bigger --samples renders the new samples with the added output too
    recipe_path, out = write_recipe(tmp_path, samples=2), tmp_path / "out"
    assert main(["run", str(recipe_path), "--out", str(out)]) == 0
    assert main(["add", str(out), "--outputs", "plane_distance"]) == 0
    capsys.readouterr()
    assert main(["run", str(recipe_path), "--out", str(out)]) == 0
    assert "0 rendered, 0 resumed" in capsys.readouterr().err
    assert main(["run", str(recipe_path), "--out", str(out), "--samples", "3"]) == 0
    samples = list(read_samples(out))
    assert [s["__key__"] for s in samples] == keys_of(3)
    assert all("plane_distance.exr" in s for s in samples)
    assert verify(out) == []


def test_rate_leaves_resumed_samples_out():
    # 8 resumed samples at once, then 2 rendered in 2 minutes: 1 sample/min, ETA
    # at that rate (rich's own speed counts the resumed samples)
    from rich.progress import Progress

    from generator.cli.console import RateColumn, RemainingColumn

    clock = [0.0]
    progress = Progress(get_time=lambda: clock[0], disable=True)
    task_id = progress.add_task("rendering", total=20)
    progress.update(task_id, completed=0, worked=0, work_start=0.0)
    for _ in range(8):
        clock[0] += 0.01
        progress.update(task_id, advance=1, worked=0)
    for worked in (1, 2):
        clock[0] = 60.0 * worked
        progress.update(task_id, advance=1, worked=worked)
    task = progress.tasks[0]
    assert RateColumn().render(task).plain == "1.0 samples/min"
    assert RemainingColumn().render(task).plain == "0:10:00"  # 10 left at 1 per minute


# ------------------------------------------------------------------------------- the kill harness


@pytest.mark.render
def test_kill_harness_three_kills(tmp_path):
    # random SIGKILLs of the parent or a worker across a 2-worker run;
    # afterwards every planned key exactly once, verify clean, no process left (bench/bench_kill.py)
    recipe = write_recipe(tmp_path, samples=8)
    record = bench_kill.campaign(recipe, tmp_path / "out", 3, seed=7, workers=2, log=lambda *a: None)
    assert len(record["kills"]) == 3
    assert record["problems"] == []
