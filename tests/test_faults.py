"""Faults survived: a killed worker, Blender aborting on one scene, a full disk, damaged shards,
and a manifest rebuilt from the shards alone."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import abort_env

from generator.cli import main
from generator.dataset import layout, shards
from generator.dataset.layout import STATE
from generator.dataset.manifest import read_manifest, recipe_fingerprint, write_manifest
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.rebuild import rebuild_manifest
from generator.dataset.shards import CorruptShardError
from generator.dataset.staging import Staging
from generator.dataset.verify import verify
from generator.image_codecs import encode_png
from generator.recipe import recipe_from_dict
from generator.storage import StorageError

RECIPE = {
    "name": "faults",
    "seed": 3,
    "samples": 6,
    "samples_per_shard": 2,
    "retries": 1,
    "render": {"width": 48, "height": 36, "samples": 2},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": 0},
}
KEYS6 = [f"s{i:07d}_v000" for i in range(6)]


class Run:
    """`opacify run ... --progress jsonl` in a subprocess, its JSON events collected as they come."""

    def __init__(self, *args, env=None):
        self.events: list[dict] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "generator.cli", "run", *map(str, args), "--progress", "jsonl"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {})},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))

    def wait_for(self, predicate, timeout=240.0) -> bool:
        end = time.time() + timeout
        while time.time() < end and self.proc.poll() is None:
            if predicate(self.events):
                return True
            time.sleep(0.05)
        return predicate(self.events)

    def finish(self, timeout=600) -> tuple[int, str]:
        try:
            err = self.proc.stderr.read()
            self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self._reader.join(timeout=10)
        return self.proc.returncode, err


def write_recipe(tmp_path, **extra) -> Path:
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump({**RECIPE, **extra}))
    return path


def rendered_samples(events):
    return [e for e in events if e["event"] == "sample" and not e.get("resumed") and not e.get("failed")]


# ------------------------------------------------------------------------- process backend, real renders


@pytest.mark.render
def test_sigkill_worker_mid_shard(tmp_path):
    """SIGKILL one of two pool workers once a sample is staged: the pool is restarted, unfinished
    shards are resubmitted, and every planned sample ends up in the dataset exactly once."""
    recipe, out = write_recipe(tmp_path), tmp_path / "out"
    run = Run(recipe, "--out", out, "--workers", 2)
    workers = lambda ev: [e["pid"] for e in ev if e["event"] == "worker"]  # noqa: E731
    assert run.wait_for(lambda ev: len(workers(ev)) == 2 and rendered_samples(ev)), run.finish()
    victim = workers(run.events)[0]
    os.kill(victim, signal.SIGKILL)
    code, err = run.finish()
    assert code == 0, err

    lost = [e for e in run.events if e["event"] == "workers_lost"]
    assert lost and str(victim) in lost[0]["exitcodes"] and lost[0]["exitcodes"][str(victim)] == -signal.SIGKILL
    assert "lost renderer worker" in err
    keys = [s["__key__"] for s in read_samples(out)]
    assert keys == KEYS6  # exactly the plan: none missing, none twice
    assert verify(out) == []
    manifest = read_manifest(out)
    assert manifest["complete"] and manifest["samples"] == 6 and manifest["failures"] == []
    # each sample reported once; staged samples of resubmitted shards were reused, not re-rendered
    reported = [e["key"] for e in run.events if e["event"] == "sample"]
    assert sorted(reported) == KEYS6
    assert not (out / STATE / "staging").exists()


@pytest.mark.render
def test_blender_abort_on_one_sample(tmp_path):
    """abort_env (tests/faults/sitecustomize.py) makes the worker os.abort() before rendering a sample,
    as a crashing Blender would: retried `retries` times in fresh workers, then recorded as failed
    with its seed and error; the other samples are all there; exit code 1 and the summary say so."""
    recipe, out = write_recipe(tmp_path, samples=4), tmp_path / "out"
    run = Run(recipe, "--out", out, "--workers", 2, env=abort_env("s0000002_v000"))
    code, err = run.finish()
    assert code == 1, err
    assert "1 failed" in err and "s0000002_v000" in err
    manifest = read_manifest(out)
    assert [s["__key__"] for s in read_samples(out)] == [k for k in KEYS6[:4] if k != "s0000002_v000"]
    assert manifest["complete"] and verify(out) == []
    [failure] = manifest["failures"]
    assert failure["key"] == "s0000002_v000" and failure["index"] == 2 and failure["seed"] == RECIPE["seed"]
    assert failure["attempts"] == RECIPE["retries"] + 1
    assert all("SIGABRT" in e for e in failure["errors"])
    lost = [e for e in run.events if e["event"] == "workers_lost"]
    assert len(lost) == RECIPE["retries"] + 1  # one fresh pool per attempt
    assert all(e["crashed_samples"] == ["s0000002_v000"] for e in lost)
    # a later run with --keep-failed does not retry the failed sample and keeps reporting it; a plain
    # rerun retries it (a failure is not for good) and, the crash gone, renders it
    assert main(["run", str(recipe), "--out", str(out), "--keep-failed"]) == 1
    assert main(["run", str(recipe), "--out", str(out)]) == 0
    assert [s["__key__"] for s in read_samples(out)] == KEYS6[:4]
    assert read_manifest(out)["failures"] == [] and verify(out) == []


def _fill(folder: Path) -> Path:
    """Write a file until the filesystem is full; returns it (delete it to free the space)."""
    filler = folder / "filler.bin"
    with open(filler, "wb", buffering=0) as f:
        for chunk in (1 << 20, 1 << 16, 1 << 12, 1 << 9):
            try:
                while True:
                    f.write(b"\0" * chunk)
            except OSError as err:
                assert err.errno == errno.ENOSPC
    return filler


@pytest.fixture
def small_disk(tmp_path):
    """A 64 MiB tmpfs (needs root and a mount-capable container); None when it cannot be mounted."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    ok = (
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)], capture_output=True).returncode
        == 0
    )
    yield mnt if ok else None
    if ok:
        subprocess.run(["umount", str(mnt)], check=False)


@pytest.mark.render
def test_disk_full_while_writing_a_shard(tmp_path, small_disk, monkeypatch, capsys):
    """The disk fills up right before shard 1 is tarred: a clear error naming the file, no shard
    (whole or partial) under any name, exit code 3; after freeing space the same command resumes
    with the staged samples (nothing re-rendered)."""
    from generator.run import pipeline

    out = (small_disk or tmp_path) / "out"
    recipe_path = write_recipe(tmp_path, samples=4)
    real_write_shard, state = shards.write_shard, {}

    def write_shard(root, plan, samples, failures):
        if plan.shard == 1 and "filler" not in state:
            if small_disk is not None:
                state["filler"] = _fill(small_disk)  # a real ENOSPC from the kernel
            else:  # no tmpfs here: simulate the kernel's answer at the shard's fsync
                state["filler"] = None

                def fsync(fd):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

                monkeypatch.setattr(os, "fsync", fsync)
        return real_write_shard(root, plan, samples, failures)

    monkeypatch.setattr(shards, "write_shard", write_shard)
    recipe = recipe_from_dict({**RECIPE, "samples": 4})
    with pytest.raises(StorageError) as info:
        pipeline.run(recipe, out)
    message = str(info.value)
    assert ".train-000001.tar.tmp" in message and "No space left on device" in message
    assert "run the same command again" in message
    assert sorted(p.name for p in (out / "shards").iterdir()) == ["train-000000.tar"]  # no partial tar
    staged = out / STATE / "staging" / "train-000001"
    assert sorted(p.name for p in staged.iterdir() if p.is_dir()) == ["s0000002_v000", "s0000003_v000"]

    # the CLI says the same with exit code 3 while the disk is still full
    capsys.readouterr()
    assert main(["run", str(recipe_path), "--out", str(out)]) == 3
    assert "storage error" in capsys.readouterr().err
    assert not (out / "shards" / "train-000001.tar").exists()

    if state["filler"] is not None:
        state["filler"].unlink()
    else:
        monkeypatch.undo()
        monkeypatch.setattr(shards, "write_shard", real_write_shard)
    summary = pipeline.run(recipe, out)
    assert summary.rendered == 0 and summary.resumed == 2 and summary.failed == 0
    assert [s["__key__"] for s in read_samples(out)] == KEYS6[:4]
    assert verify(out) == []
    print("disk full via", "tmpfs" if small_disk is not None else "monkeypatched fsync")


# --------------------------------------------------------------------------- damaged shards (no render)


def fake_recipe(**extra):
    return recipe_from_dict(
        {
            "name": "t",
            "samples": 6,
            "samples_per_shard": 3,
            "outputs": ["transparent", "depth"],
            "render": {"width": 16, "height": 12},
            **extra,
        }
    )


def fake_dataset(root: Path, recipe=None, fail=()):
    from generator.image_codecs import exr_bytes

    recipe = recipe or fake_recipe()
    plans = shard_plans(recipe)
    for plan in plans:
        staging = Staging(root, plan)
        keys = plan_keys(plan)
        for i, key in zip(plan.indices, keys, strict=True):
            if i in fail:
                staging.fail(key, {"key": key, "index": i, "seed": recipe.seed, "attempts": 3, "errors": ["boom"]})
                continue
            rng = np.random.default_rng(i)
            staging.put(
                key,
                {
                    "transparent.png": encode_png(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)),
                    "depth.exr": exr_bytes({"Z": rng.uniform(0, 1, (12, 16)).astype(np.float32)}),
                    "meta.json": json.dumps({"index": i, "scene": {"dropped": []}}).encode(),
                },
            )
        shards.write_shard(root, plan, staging.samples(keys), staging.failures(keys))
        staging.remove()
    layout.write_json_atomic(
        root / STATE / "recipe.json",
        {"fingerprint": recipe_fingerprint(recipe), "recipe": recipe.model_dump(mode="json")},
    )
    return recipe, write_manifest(root, recipe, plans)


def flip_in_sample(path: Path, key: str, member: str = "transparent.png") -> None:
    """Flip one bit inside the payload of `key`.`member` (tar headers stay valid)."""
    import tarfile

    with tarfile.open(path) as tar:
        info = tar.getmember(f"{key}.{member}")
    data = bytearray(path.read_bytes())
    data[info.offset_data + info.size // 2] ^= 0x10
    path.write_bytes(bytes(data))


def test_truncated_shard_verify_and_reader(tmp_path):
    fake_dataset(tmp_path)
    path = tmp_path / "shards" / "train-000000.tar"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.55)])  # cuts into the second sample
    problems = verify(tmp_path)
    assert any("train-000000" in p and "sha256" in p for p in problems)
    assert any("train-000000" in p and "truncated" in p for p in problems), problems
    assert any("train-000000" in p and "s0000002_v000" in p and "members" in p for p in problems), problems
    assert not any("train-000001" in p for p in problems)

    with pytest.raises(CorruptShardError):
        list(read_samples(tmp_path))  # default: fail loudly
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        keys = [s["__key__"] for s in read_samples(tmp_path, on_error="skip")]
    assert "s0000002_v000" not in keys and keys[-3:] == ["s0000003_v000", "s0000004_v000", "s0000005_v000"]
    assert set(keys) <= set(KEYS6) and len(keys) == len(set(keys))
    with pytest.raises(ValueError):
        read_samples(tmp_path, on_error="ignore")


def test_bit_flipped_shard_verify_and_reader(tmp_path):
    fake_dataset(tmp_path)
    path = tmp_path / "shards" / "train-000001.tar"
    flip_in_sample(path, "s0000004_v000")
    problems = verify(tmp_path)
    assert any("train-000001" in p and "sha256" in p for p in problems)
    assert any(p.startswith("train-000001.tar/s0000004_v000") and "changed" in p for p in problems), problems
    assert not any("s0000003_v000" in p or "s0000005_v000" in p for p in problems)
    assert main(["verify", str(tmp_path)]) == 1

    # the tar itself still reads: only the sha256 check catches a payload flip
    assert len(list(read_samples(tmp_path))) == 6
    with pytest.raises(CorruptShardError, match="train-000001"):
        list(read_samples(tmp_path, check_sha256=True))
    with pytest.warns(UserWarning, match="train-000001"):
        keys = [s["__key__"] for s in read_samples(tmp_path, on_error="skip", check_sha256=True)]
    assert keys == KEYS6[:3]


# ------------------------------------------------------------------------------------ rebuild manifest


def _without_volatile(manifest: dict) -> dict:
    return {k: v for k, v in manifest.items() if k != "versions"}


def test_rebuild_manifest_from_shards(tmp_path):
    recipe, original = fake_dataset(tmp_path, fail={4})
    records = {p.name: json.loads(p.read_text()) for p in (tmp_path / STATE / "shards").iterdir()}

    # manifest gone, records kept: identical, failures with their original errors
    (tmp_path / "manifest.json").unlink()
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 0
    assert _without_volatile(read_manifest(tmp_path)) == _without_volatile(original)

    # manifest and records gone: the same shards, keys and sha256 where whole; the failed key, known
    # only as absent from its tar, is not done (a run renders it, not a failure)
    (tmp_path / "manifest.json").unlink()
    shutil.rmtree(tmp_path / STATE / "shards")
    rebuilt = rebuild_manifest(tmp_path)
    assert rebuilt["shards"] == original["shards"][:1]
    assert rebuilt["failures"] == [] and rebuilt["samples"] == 3 and rebuilt["complete"] is False
    new_records = {p.name: json.loads(p.read_text()) for p in (tmp_path / STATE / "shards").iterdir()}
    assert new_records["train-000000.json"] == records["train-000000.json"]
    assert new_records["train-000001.json"]["keys"] == ["s0000003_v000", "s0000005_v000"]
    assert new_records["train-000001.json"]["failures"] == []
    assert verify(tmp_path) == []


def test_rebuild_manifest_needs_a_recipe(tmp_path, capsys):
    recipe, original = fake_dataset(tmp_path)
    shutil.rmtree(tmp_path / STATE)
    (tmp_path / "manifest.json").unlink()
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 2
    recipe_path = tmp_path / "r.yaml"
    recipe_path.write_text(yaml.safe_dump(recipe.model_dump(mode="json")))
    assert main(["verify", str(tmp_path), "--rebuild-manifest", "--recipe", str(recipe_path)]) == 0
    assert "no digest survived for train-000000.tar, train-000001.tar" in " ".join(capsys.readouterr().err.split())
    assert _without_volatile(read_manifest(tmp_path)) == _without_volatile(original)


@pytest.mark.render
def test_rebuild_manifest_of_a_rendered_dataset(rendered, tmp_path):
    _, root, _ = rendered
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    original = read_manifest(copy)
    (copy / "manifest.json").unlink()
    shutil.rmtree(copy / STATE / "shards")
    assert main(["verify", str(copy), "--rebuild-manifest"]) == 0
    assert read_manifest(copy) == original  # no timestamps in the manifest: equal as a whole
