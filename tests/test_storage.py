"""fsspec output URLs (generator.dataset.target), worker recycling, and Ctrl-C with a process pool."""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import subprocess
import sys
import tarfile
import threading
import time
import uuid
from pathlib import Path

import fsspec
import pytest
import yaml
from conftest import tiny_recipe
from fsspec.implementations.memory import MemoryFileSystem

from generator.cli import main
from generator.dataset.layout import STATE
from generator.dataset.manifest import read_manifest
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.target import Target, _asset_paths, default_staging, is_url
from generator.dataset.verify import verify
from generator.run import output
from generator.run import worker as worker_mod
from generator.run.pipeline import run
from generator.run.worker import WorkerSpec
from generator.storage import StorageError

VOLATILE_META = ("timings", "versions")


def comparable(sample: dict) -> tuple[dict, dict]:
    """meta.json without run-dependent fields, and every other member's bytes."""
    meta = json.loads(sample["meta.json"])
    for k in VOLATILE_META:
        meta.pop(k)
    return meta, {k: v for k, v in sample.items() if not k.startswith("__") and k != "meta.json"}


def url_samples(url: str) -> list[dict]:
    """The samples of the shards listed in the manifest at `url` (raw bytes, like read_samples)."""
    target = Target(url)
    samples = []
    for shard in read_manifest(url)["shards"]:
        with tarfile.open(fileobj=io.BytesIO(target.fs.cat_file(target.path(shard["path"])))) as tar:
            by_key: dict[str, dict] = {}
            for info in tar:
                key, _, member = info.name.partition(".")
                by_key.setdefault(key, {"__key__": key})[member] = tar.extractfile(info).read()
        samples += by_key.values()
    return samples


def assert_same_dataset(local: Path, url: str) -> None:
    """Same shards, keys, members, scene descriptions and pixels as the local-path run."""
    ml, mu = read_manifest(local), read_manifest(url)
    assert [(s["name"], s["keys"], s["count"]) for s in ml["shards"]] == [
        (s["name"], s["keys"], s["count"]) for s in mu["shards"]
    ]
    assert (ml["members"], ml["complete"], ml["failures"]) == (mu["members"], mu["complete"], mu["failures"])
    a, b = list(read_samples(local)), url_samples(url)
    assert [s["__key__"] for s in a] == [s["__key__"] for s in b]
    for sa, sb in zip(a, b, strict=True):
        assert comparable(sa) == comparable(sb), sa["__key__"]
    target = Target(url)
    for rel in _asset_paths(b):  # every mesh / HDR the samples name is at the target
        assert target.exists(rel), rel


def names(url: str, rel: str) -> list[str]:
    target = Target(url)
    return sorted(Path(p).name for p in target.fs.ls(target.path(rel), detail=False)) if target.exists(rel) else []


def write_recipe(tmp_path: Path, recipe) -> Path:
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe.model_dump(mode="json")))
    return path


# ------------------------------------------------------------------------------------ fsspec targets


@pytest.mark.render
def test_memory_target_equals_local_run(rendered, tmp_path, capsys):
    recipe, local, _ = rendered
    url = f"memory://opacify-test/{uuid.uuid4().hex}/ds"
    summary = run(recipe, url, staging=tmp_path / "staging")
    assert summary.failed == 0 and summary.rendered == 3 and summary.out == url
    assert_same_dataset(local, url)
    assert not list((tmp_path / "staging" / "shards").glob("*.tar"))  # published: the staging keeps no tars
    assert not (tmp_path / "staging" / STATE / "staging").exists()
    assert names(url, "shards") == ["train-000000.tar", "train-000001.tar"]  # no temporary names left

    assert verify(url) == []
    assert main(["verify", url]) == 0
    capsys.readouterr()
    assert main(["info", url, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["samples"] == 3
    assert info["bytes"]["shards"] == sum(s["bytes"] for s in read_manifest(url)["shards"])

    # manifest and records rebuilt at the target from its tars alone
    target, before = Target(url), read_manifest(url)
    target.fs.rm(target.path("manifest.json"))
    target.fs.rm(target.path(f"{STATE}/shards"), recursive=True)
    assert main(["verify", url, "--rebuild-manifest"]) == 0
    assert read_manifest(url) == before

    # a damaged shard at the target is caught by name
    path = target.path("shards/train-000001.tar")
    data = bytearray(target.fs.cat_file(path))
    data[len(data) // 2] ^= 0xFF
    target.fs.pipe_file(path, bytes(data))
    assert any("train-000001" in p and "sha256" in p for p in verify(url))
    assert main(["verify", url]) == 1

    with pytest.raises(ValueError, match="memory://"):
        run(recipe, url, workers=2)
    target.fs.rm(target.path(""), recursive=True)


@pytest.mark.render
def test_marker_plate_texture_is_published(tmp_path):
    """Every asset a sample names goes to the target, the pose plate's textures/ PNG included."""
    recipe = tiny_recipe(
        samples=1,
        views_per_scene=1,
        markers={"enabled": True},
        render={"width": 32, "height": 24, "samples": 1},
        outputs=["transparent"],
    )
    url = f"memory://opacify-test/{uuid.uuid4().hex}/plate"
    assert run(recipe, url, staging=tmp_path / "staging").failed == 0
    samples = url_samples(url)
    texture = json.loads(samples[0]["meta.json"])["markers"]["texture"]
    assert texture.startswith("textures/") and texture in _asset_paths(samples)
    target = Target(url)
    assert target.fs.cat_file(target.path(texture)) == (tmp_path / "staging" / texture).read_bytes()
    target.fs.rm(target.path(""), recursive=True)


@pytest.mark.render
def test_file_target_resumes_from_the_target(rendered, tmp_path):
    """file:// gives a plain dataset folder; a run whose staging is lost resumes from the target's
    tars and records: a tar without its record is reused, a missing shard is rendered again."""
    recipe, local, _ = rendered
    remote = tmp_path / "remote"
    url = f"file://{remote}"
    assert main(["run", str(write_recipe(tmp_path, recipe)), "--out", url, "--staging", str(tmp_path / "s1")]) == 0
    assert_same_dataset(local, url)
    assert verify(remote) == []  # readable as a local dataset folder too
    assert [s["__key__"] for s in read_samples(remote)] == [s["__key__"] for s in read_samples(local)]
    assert run(recipe, url, staging=tmp_path / "s1").rendered == 0  # nothing left to do

    # staging lost, and the run was killed between shard 1's tar and its record
    (remote / STATE / "shards" / "train-000001.json").unlink()
    summary = run(recipe, url, staging=tmp_path / "s2")
    assert (summary.rendered, summary.resumed) == (0, 1)  # restaged from the target's tar
    assert_same_dataset(local, url)

    # staging lost, and shard 1 never reached the target
    (remote / STATE / "shards" / "train-000001.json").unlink()
    (remote / "shards" / "train-000001.tar").unlink()
    summary = run(recipe, url, staging=tmp_path / "s3")
    assert (summary.rendered, summary.resumed) == (1, 0)
    assert_same_dataset(local, url)

    # growing the dataset: shard 1 at the target takes one more sample, its first is reused
    before = (remote / "shards" / "train-000000.tar").read_bytes()
    summary = run(recipe.with_overrides(samples=4), url, staging=tmp_path / "s4")
    assert (summary.rendered, summary.resumed) == (1, 1)
    keys = [s["__key__"] for s in url_samples(url)]
    assert keys == ["s0000000_v000", "s0000000_v001", "s0000001_v000", "s0000001_v001"]
    assert (remote / "shards" / "train-000000.tar").read_bytes() == before and verify(remote) == []

    with pytest.raises(output.DatasetExistsError):  # another recipe is refused at the target
        run(tiny_recipe(seed=8), url, staging=tmp_path / "s5")


class FullMemoryFS(MemoryFileSystem):
    """memory:// with a quota on shard bytes: an upload past it writes what fits, then fails with
    ENOSPC, as a full disk or bucket quota would."""

    protocol = "fullmem"
    store: dict = {}
    pseudo_dirs = [""]
    limit: int | None = None
    used = 0

    @classmethod
    def _strip_protocol(cls, path):
        return super()._strip_protocol(path.removeprefix("fullmem://") if isinstance(path, str) else path)

    def put_file(self, lpath, rpath, **kwargs):
        data, cls = Path(lpath).read_bytes(), type(self)
        if "/shards/" in rpath and cls.limit is not None and cls.used + len(data) > cls.limit:
            self.pipe_file(rpath, data[: max(0, cls.limit - cls.used)])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        cls.used += len(data) if "/shards/" in rpath else 0
        return super().put_file(lpath, rpath, **kwargs)


@pytest.mark.render
def test_full_target_stops_cleanly_and_resumes(rendered, tmp_path, capsys):
    """The target fills up while shard 1 is uploaded: a clear storage error, nothing under shard 1's
    name (nor a temporary one), exit code 3; once space is freed the same run completes from the
    staged shard, every planned sample exactly once."""
    recipe, local, _ = rendered
    fsspec.register_implementation("fullmem", FullMemoryFS, clobber=True)
    sizes = [s["bytes"] for s in read_manifest(local)["shards"]]
    FullMemoryFS.limit, FullMemoryFS.used = sizes[0] + sizes[1] // 2, 0
    url, staging = f"fullmem://quota/{uuid.uuid4().hex}", tmp_path / "staging"

    with pytest.raises(StorageError) as info:
        run(recipe, url, staging=staging)
    message = str(info.value)
    assert "could not publish shards/train-000001.tar" in message and "No space left on device" in message
    assert "run the same command again" in message
    assert names(url, "shards") == ["train-000000.tar"]
    assert names(url, f"{STATE}/shards") == ["train-000000.json"]
    stopped = read_manifest(url)  # kept true while the run went: shard 0 only
    assert [s["name"] for s in stopped["shards"]] == ["train-000000.tar"]
    assert not stopped["complete"] and "writing" not in stopped

    capsys.readouterr()  # the CLI says the same with exit code 3 while the target is still full
    assert main(["run", str(write_recipe(tmp_path, recipe)), "--out", url, "--staging", str(staging)]) == 3
    assert "storage error" in capsys.readouterr().err
    assert names(url, "shards") == ["train-000000.tar"]

    FullMemoryFS.limit = None  # space freed
    summary = run(recipe, url, staging=staging)
    assert (summary.rendered, summary.resumed, summary.failed) == (0, 1, 0)  # nothing rendered twice
    keys = [s["__key__"] for s in url_samples(url)]
    assert keys == [k for p in shard_plans(recipe) for k in plan_keys(p)]
    assert read_manifest(url)["complete"] and verify(url) == []
    assert_same_dataset(local, url)


def test_object_store_uploads_go_straight_to_the_final_name(tmp_path):
    """No rename on object stores: an object appears only once its upload completed; one whose
    upload failed part-way is removed, never left under its name."""
    fsspec.register_implementation("fullmem", FullMemoryFS, clobber=True)
    url = f"fullmem://direct/{uuid.uuid4().hex}"
    target = Target(url)
    target.direct = True  # as for s3://, gs://, az://
    local = tmp_path / "x.tar"
    local.write_bytes(b"x" * 1000)
    FullMemoryFS.limit, FullMemoryFS.used = 1500, 0
    try:
        target.put(local, "shards/a.tar")
        with pytest.raises(StorageError, match="No space left on device"):
            target.put(local, "shards/b.tar")
    finally:
        FullMemoryFS.limit = None
    assert names(url, "shards") == ["a.tar"] and target.fs.cat_file(target.path("shards/a.tar")) == b"x" * 1000


def test_concurrent_uploads_of_one_file(tmp_path):
    """Jobs of a SLURM array finishing together all upload manifest.json: unique temporary names."""
    url, local, errors = f"file://{tmp_path / 'remote'}", tmp_path / "manifest.json", []
    local.write_text("{}")

    def put():
        try:
            Target(url).put(local, "manifest.json")
        except OSError as err:
            errors.append(err)

    threads = [threading.Thread(target=put) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and sorted(p.name for p in (tmp_path / "remote").iterdir()) == ["manifest.json"]


def test_url_detection_and_staging_folder(tmp_path, capsys):
    assert is_url("s3://bucket/prefix") and is_url("file:///abs") and is_url("memory://x")
    assert not is_url("data/x") and not is_url(Path("s3://x")) and not is_url("C:\\data")
    a, b = default_staging("s3://bucket/ds"), default_staging("s3://bucket/ds/")
    assert a == b and a != default_staging("s3://bucket/other") and "bucket_ds" in a.name
    recipe = write_recipe(tmp_path, tiny_recipe())
    assert main(["run", str(recipe), "--out", str(tmp_path / "o"), "--staging", str(tmp_path / "s")]) == 2
    assert main(["run", str(recipe), "--out", str(tmp_path / "o"), "--recycle-after", "-1"]) == 2
    assert not (tmp_path / "o").exists()
    assert main(["verify", "memory://no/such/dataset"]) == 2
    assert "no dataset at memory://no/such/dataset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # argparse: unknown protocol (or its driver missing)
        main(["run", str(recipe), "--out", "nosuchfs://bucket/x"])
    assert exit_.value.code == 2 and "nosuchfs://bucket/x" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ worker recycling


@pytest.mark.render
def test_recycle_after_keeps_outputs(rendered, tmp_path, monkeypatch):
    """A fresh renderer after every render (N=1) gives the same samples as one long-lived renderer."""
    recipe, local, _ = rendered
    made = []
    real = worker_mod.make_renderer
    monkeypatch.setattr(worker_mod, "make_renderer", lambda *a, **k: made.append(a) or real(*a, **k))
    summary = run(recipe, tmp_path / "out", recycle_after=1)
    assert summary.rendered == 3 and len(made) == 3  # the first renderer, then one per later sample
    a, b = list(read_samples(local)), list(read_samples(tmp_path / "out"))
    assert [s["__key__"] for s in a] == [s["__key__"] for s in b]
    for sa, sb in zip(a, b, strict=True):
        assert comparable(sa) == comparable(sb), sa["__key__"]  # bit-identical pixels, same scenes

    from generator.run.ray_backend import ShardActor  # a Ray actor's Worker gets the same setting (Ray not needed)

    spec = WorkerSpec(recipe.model_dump_json(), str(tmp_path / "actor"), "cycles", 1, recycle_after=5)
    actor = ShardActor(spec, None)
    assert (actor.worker.recycle_after, actor.worker.target) == (5, None)
    actor.worker.close()


# ------------------------------------------------------------------------------------ Ctrl-C, --workers 2


def in_flight_keys(out: Path) -> set[str]:
    keys = set()
    for marker in out.glob(".opacify/staging/*/*.inflight.json"):
        try:
            keys.add(json.loads(marker.read_text())["key"])
        except FileNotFoundError:  # that sample just finished
            pass
    return keys


class TerminalRun:
    """`opacify run ... --workers 2 --progress jsonl` in its own process group, as a terminal runs a
    job (Ctrl-C there signals the whole group); its JSON events collected as they come."""

    def __init__(self, recipe_path: Path, out: Path):
        self.events: list[dict] = []
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "generator.cli",
                "run",
                str(recipe_path),
                "--out",
                str(out),
                "--workers",
                "2",
                "--progress",
                "jsonl",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.reader = threading.Thread(
            target=lambda: self.events.extend(json.loads(line) for line in self.proc.stdout if line.startswith("{")),
            daemon=True,
        )
        self.reader.start()

    def wait_for(self, event: str, count: int = 1) -> None:
        end = time.time() + 300
        while time.time() < end and self.proc.poll() is None and sum(e["event"] == event for e in self.events) < count:
            time.sleep(0.02)
        assert self.proc.poll() is None, f"run ended before it could be interrupted: {self.proc.communicate()}"

    def ctrl_c(self, times: int = 1) -> tuple[int, str]:
        try:
            for _ in range(times):
                os.killpg(self.proc.pid, signal.SIGINT)
                time.sleep(0.2)
            _, err = self.proc.communicate(timeout=300)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.reader.join(timeout=10)
        return self.proc.returncode, err


@pytest.mark.render
def test_ctrl_c_with_workers_stops_after_the_current_samples(tmp_path):
    """Ctrl-C in a terminal signals the whole process group. Pool workers ignore it: the parent stops
    them after the sample each is rendering (kept, no attempt used), exits 130, and the same command
    resumes to exactly the planned samples."""
    recipe = tiny_recipe(samples=8, views_per_scene=1, render={"width": 48, "height": 36, "samples": 2})
    recipe_path, out = write_recipe(tmp_path, recipe), tmp_path / "out"
    run_ = TerminalRun(recipe_path, out)
    run_.wait_for("sample")
    in_flight = in_flight_keys(out)
    code, err = run_.ctrl_c()
    assert code == 130, err
    assert "resume" in err
    assert not [e for e in run_.events if e["event"] == "workers_lost"], err  # no worker died of the signal
    staged = {p.name for p in out.glob(".opacify/staging/*/*") if p.is_dir()}
    tarred = {k for p in out.glob(".opacify/shards/*.json") for k in json.loads(p.read_text())["keys"]}
    assert in_flight <= staged | tarred  # the samples being rendered at Ctrl-C were finished and kept
    assert not list(out.glob(".opacify/staging/*/*.crashes.json"))

    assert main(["run", str(recipe_path), "--out", str(out)]) == 0
    manifest = read_manifest(out)
    assert manifest["complete"] and manifest["failures"] == []
    assert [s["__key__"] for s in read_samples(out)] == [f"s{i:07d}_v000" for i in range(8)]
    assert verify(out) == []


@pytest.mark.render
def test_second_ctrl_c_stops_workers_at_once(tmp_path):
    """A second Ctrl-C does not wait for the samples being rendered (slow ones here): the workers
    are stopped at once, and their samples use no attempt (no in-flight marker or crash record left)."""
    recipe = tiny_recipe(samples=4, views_per_scene=1, render={"width": 96, "height": 72, "samples": 256})
    recipe_path, out = write_recipe(tmp_path, recipe), tmp_path / "out"
    run_ = TerminalRun(recipe_path, out)
    run_.wait_for("worker", 2)
    pids = [e["pid"] for e in run_.events if e["event"] == "worker"]
    code, err = run_.ctrl_c(times=2)
    assert code == 130, err
    assert not any(e["event"] == "sample" for e in run_.events)
    assert not [p for p in out.glob(".opacify/staging/*/*") if p.is_dir()]  # abandoned, not finished
    assert not list(out.glob(".opacify/staging/*/*.inflight.json"))
    assert not list(out.glob(".opacify/staging/*/*.crashes.json"))
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
