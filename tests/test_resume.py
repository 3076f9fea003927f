"""Kill a real `opacify run` mid-shard, resume it, and check every planned sample exists exactly once."""

from __future__ import annotations

import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest
import yaml

from generator.cli import main
from generator.dataset.layout import STATE
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify

pytestmark = pytest.mark.render

RECIPE = {
    "name": "resume",
    "seed": 3,
    "samples": 6,
    "samples_per_shard": 2,
    "render": {"width": 48, "height": 36, "samples": 2},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": 0},
}


def opacify(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "generator.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(predicate, timeout=180.0):
    end = time.time() + timeout
    while time.time() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def staged_in_second_shard(out: Path) -> bool:
    folder = out / STATE / "staging" / "train-000001"
    return folder.is_dir() and any(p.is_dir() and not p.name.endswith(".tmp") for p in folder.iterdir())


def test_killed_run_resumes_exactly(tmp_path):
    recipe_path = tmp_path / "recipe.yaml"
    recipe_path.write_text(yaml.safe_dump(RECIPE))
    out = tmp_path / "out"

    proc = opacify("run", recipe_path, "--out", out)
    try:
        assert wait_for(lambda: staged_in_second_shard(out) or proc.poll() is not None)
        assert proc.poll() is None, f"run ended before it could be killed: {proc.communicate()}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()

    # Whatever is under a final shard name is complete and readable.
    finals = sorted((out / "shards").glob("*.tar"))
    assert [p.name for p in finals] == ["train-000000.tar"]
    with tarfile.open(finals[0]) as tar:
        assert len({m.name.split(".")[0] for m in tar}) == 2

    rerun = subprocess.run(
        [sys.executable, "-m", "generator.cli", "run", str(recipe_path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert rerun.returncode == 0, rerun.stderr
    assert "1 resumed" in rerun.stderr or "2 resumed" in rerun.stderr, rerun.stderr  # staged work was kept

    keys = [s["__key__"] for s in read_samples(out)]
    assert keys == [f"s{i:07d}_v000" for i in range(6)]
    assert verify(out) == []
    manifest = read_manifest(out)
    assert manifest["complete"] and manifest["samples"] == 6
    assert not (out / STATE / "staging").exists()
    assert not list((out / "shards").glob(".*.tmp"))

    # Growing the dataset renders only the new samples and keeps the old ones.
    before = (out / "shards" / "train-000000.tar").read_bytes()
    assert main(["run", str(recipe_path), "--out", str(out), "--samples", "7"]) == 0
    keys = [s["__key__"] for s in read_samples(out)]
    assert keys == [f"s{i:07d}_v000" for i in range(7)]
    assert (out / "shards" / "train-000000.tar").read_bytes() == before

    # A corrupted shard is caught by name.
    shard = out / "shards" / "train-000001.tar"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    problems = verify(out)
    assert any("train-000001" in p and "sha256" in p for p in problems)
    assert main(["verify", str(out)]) == 1


def test_interrupt_message_and_exit_code(tmp_path):
    """Ctrl-C (SIGINT) exits 130 and says how to resume."""
    recipe_path = tmp_path / "recipe.yaml"
    recipe_path.write_text(yaml.safe_dump({**RECIPE, "samples": 4}))
    out = tmp_path / "out"
    proc = opacify("run", recipe_path, "--out", out)
    try:
        assert wait_for(lambda: (out / STATE / "staging").exists() or proc.poll() is not None)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "resume" in err
    for p in (out / "shards").glob("*.tar") if (out / "shards").exists() else []:
        with tarfile.open(p) as tar:  # any final shard is whole: 2 samples of 7 members each
            assert len(tar.getmembers()) == 2 * 7
