"""Damaged state files and hostile inputs give one line and the way out, never a traceback.

The run's own state under .opacify/ (in-flight markers, failure and crash records, shard records,
recipe.json), an `opacify eval` prediction folder and a benchmark's real-frame folder, each damaged
as a user or a crashed disk would. The fake renderer of test_hostile_data stands in for Cycles.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from test_hostile_data import RECIPE, make_recipe
from test_hostile_data import fake_render as fake_render  # a fixture, used by name

from generator.cli import main
from generator.dataset.layout import RECIPE_STATE, STATE
from generator.dataset.verify import verify
from generator.run import pipeline


def said(capsys) -> str:
    captured = capsys.readouterr()
    return " ".join((captured.out + captured.err).split())


@pytest.fixture
def ds(tmp_path, fake_render) -> tuple[Path, Path]:
    """A finished fake-rendered dataset and its recipe file."""
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump(RECIPE))
    pipeline.run(make_recipe(), tmp_path / "ds")
    return tmp_path / "ds", recipe


def run(ds, recipe, *extra) -> int:
    return main(["run", str(recipe), "--out", str(ds), *extra])


def staging_file(ds: Path, name: str) -> Path:
    folder = ds / STATE / "staging" / "train-000000"
    folder.mkdir(parents=True, exist_ok=True)
    return folder / name


@pytest.mark.parametrize(
    "name, content",
    [
        ("s0000000_v000.inflight.json", "{not json"),
        ("s0000000_v000.inflight.json", "[1, 2, 3]"),
        ("s0000001_v000.failed.json", '"garbage"'),
    ],
)
def test_a_damaged_staging_record_is_one_line_naming_it(ds, capsys, name, content):
    root, recipe = ds
    (root / "manifest.json").unlink()  # the shard must be worked on again for its staging to be read
    shutil.rmtree(root / STATE / "shards")
    staging_file(root, name).write_text(content)
    assert run(root, recipe, "--keep-failed") == 2
    out = said(capsys)
    assert name in out and "delete it and run again" in out and "Traceback" not in out, out
    staging_file(root, name).unlink()  # the way out it names
    assert run(root, recipe) == 0
    assert verify(root) == []


def test_a_cut_recipe_state_names_the_rebuild_that_writes_it_again(ds, capsys):
    root, recipe = ds
    path = root / RECIPE_STATE
    path.write_text(path.read_text()[:40])
    assert run(root, recipe) == 2
    out = said(capsys)
    assert "recipe.json is damaged" in out and "--rebuild-manifest --recipe" in out, out
    assert main(["verify", str(root), "--rebuild-manifest", "--recipe", str(recipe)]) == 0
    assert run(root, recipe) == 0


@pytest.mark.parametrize("record", ["[1, 2, 3]", '{"failures": "garbage"}', "{not json"])
def test_a_damaged_shard_record_is_rebuilt_from_its_tar(ds, capsys, record, fake_render):
    root, recipe = ds
    (root / STATE / "shards" / "train-000000.json").write_text(record)
    fake_render.clear()
    assert run(root, recipe) == 0
    assert fake_render == []  # re-packed from the tar, nothing rendered
    assert verify(root) == []


def test_eval_of_a_prediction_that_does_not_decode_names_it(ds, tmp_path, capsys):
    root, _ = ds
    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / "s0000000_v000.png").write_text("not a png")
    assert main(["eval", str(pred), str(root)]) == 2
    out = said(capsys)
    assert "s0000000_v000.png does not decode" in out and "Traceback" not in out, out


@pytest.mark.parametrize(
    "metadata", ["{garbage", "[1, 2]", '{"test": "scene1"}', '{"test": [1]}', '{"total_scenes": "x"}']
)
def test_benchmark_with_a_garbage_transcg_metadata_is_one_line(ds, tmp_path, capsys, metadata):
    root, _ = ds
    real = tmp_path / "real"
    (real / "scene1").mkdir(parents=True)
    (real / "metadata.json").write_text(metadata)
    (real / "scene1" / "metadata.json").write_text('{"D435_valid_perspective_list": "x"}')
    split = ["--split", "all"] if "total_scenes" in metadata else []
    assert main(["benchmark", "depth-completion", "--train", str(root), "--real", str(real), *split]) == 2
    out = said(capsys)
    assert "metadata.json" in out and "Traceback" not in out, out


@pytest.mark.parametrize("config", ["/etc/passwd", "/nonexistent/config.ocio"])
def test_a_tone_curve_whose_ocio_config_does_not_load_fails_before_any_render(
    tmp_path, fake_render, monkeypatch, capsys, config
):
    from generator.recipe import RecipeError

    monkeypatch.setenv("OCIO", config)
    recipe = make_recipe(camera={"tone": "agx"})
    with pytest.raises(RecipeError, match="camera.tone"):
        pipeline.run(recipe, tmp_path / "out")
    assert fake_render == []
    path = tmp_path / "agx.yaml"
    path.write_text(yaml.safe_dump(recipe.model_dump(mode="json")))
    assert main(["validate", str(path)]) == 2
    out = said(capsys)
    assert f"OCIO={config}" in out and "Traceback" not in out, out


# ------------------------------------------------------- crashes and a lost manager, in real processes

FAKE_RUN = Path(__file__).parent / "faults" / "fake_run.py"


def fake_run(recipe: Path, out: Path, *args, env=None, wait=True):
    """`opacify run` with tests/faults/fake_run.py's renderer, in a process of its own."""
    command = [sys.executable, str(FAKE_RUN), "run", str(recipe), "--out", str(out), *map(str, args)]
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}
    )
    if wait:
        proc.communicate(timeout=300)
    return proc


@pytest.mark.slow
def test_a_sample_that_crashes_a_single_process_run_ends_as_failed(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({**RECIPE, "retries": 1}))
    out, env = tmp_path / "out", {"OPACIFY_TEST_ABORT_KEYS": "s0000001_v000"}
    for _ in range(2):  # two attempts: each kills the whole run, as an aborting Blender does
        assert fake_run(recipe, out, "--workers", 1, env=env).returncode == -signal.SIGABRT
    proc = subprocess.run(
        [sys.executable, str(FAKE_RUN), "run", str(recipe), "--out", str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=300,
    )
    assert proc.returncode == 1, proc.stderr  # done, with one failed sample
    err = " ".join(proc.stderr.split())
    assert "crashed while rendering s0000001_v000" in err and "Traceback" not in err, err
    manifest = json.loads((out / "manifest.json").read_text())
    assert [f["key"] for f in manifest["failures"]] == ["s0000001_v000"] and manifest["samples"] == 5
    errors = manifest["failures"][0]["errors"]
    assert len(errors) == 2 and all("Fatal Python error: Aborted" in e for e in errors), errors
    assert verify(out) == []


@pytest.mark.slow
def test_a_killed_manager_stops_the_pool_with_one_line(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({**RECIPE, "samples": 12}))
    out = tmp_path / "out"
    proc = fake_run(recipe, out, "--workers", 2, env={"OPACIFY_TEST_SLOW_S": "0.5"}, wait=False)
    deadline, manager = time.time() + 120, None
    while time.time() < deadline and manager is None and proc.poll() is None:
        staged = list((out / STATE / "staging").rglob("*.sha256.json")) if (out / STATE).exists() else []
        children = [pid for pid in _children(proc.pid) if _spawned(pid)]
        if staged and len(children) == 3:  # the manager, started first, and two workers
            manager = min(children)
        time.sleep(0.05)
    assert manager is not None, proc.communicate()
    os.kill(manager, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    said = " ".join(err.split())
    assert proc.returncode == 1, said
    assert "the run's manager process died; run the same command again" in said, said
    assert "Traceback" not in said and "Broken pipe" not in said, said
    again = fake_run(recipe, out, "--workers", 2)
    assert again.returncode == 0 and verify(out) == []


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


def _spawned(pid: int) -> bool:
    """A multiprocessing spawn child (pool worker or manager), not the resource tracker."""
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


# ------------------------------------------------------------------------ doctor: what is wrong, what to run


def test_doctor_names_each_problem_and_the_command_that_repairs_it(ds, capsys):
    root, recipe = ds
    assert main(["doctor", str(root)]) == 0
    assert "is healthy" in said(capsys)

    shard = root / "shards" / "train-000000.tar"
    shutil.copy(shard, root / "shards" / "train-000007.tar")
    shard.write_bytes(shard.read_bytes()[:1500])
    staging_file(root, "s0000001_v000.inflight.json").write_text("{cut")
    assert main(["doctor", str(root)]) == 1
    out = said(capsys)
    assert f"repair: rm {root / 'shards' / 'train-000007.tar'}" in out, out
    assert f"repair: rm {staging_file(root, 's0000001_v000.inflight.json')}" in out, out
    assert f"opacify verify {root} --rebuild-manifest then opacify run RECIPE --out {root}" in out, out

    (root / "shards" / "train-000007.tar").unlink()  # the repairs, as printed
    staging_file(root, "s0000001_v000.inflight.json").unlink()
    assert main(["verify", str(root), "--rebuild-manifest"]) == 0  # shard 0 quarantined: incomplete
    capsys.readouterr()
    assert main(["doctor", str(root)]) == 1
    assert f"repair: opacify run RECIPE --out {root}" in said(capsys)
    assert run(root, recipe) == 0
    capsys.readouterr()
    assert main(["doctor", str(root)]) == 0


def test_doctor_of_a_folder_without_its_manifest_or_recipe_state(ds, capsys):
    root, _ = ds
    (root / "manifest.json").unlink()
    (root / RECIPE_STATE).write_text("{cut")
    assert main(["doctor", str(root)]) == 1
    out = said(capsys)
    assert "recipe.json is damaged" in out and f"opacify verify {root} --rebuild-manifest --recipe RECIPE" in out, out
