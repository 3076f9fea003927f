"""Damaged state files and hostile inputs give one line and the way out, never a traceback.

The run's own state under .opacify/ (in-flight markers, failure and crash records, shard records,
recipe.json), an `opacify eval` prediction folder and a benchmark's real-frame folder, each damaged
as a user or a crashed disk would. The fake renderer of test_hostile_data stands in for Cycles.
"""

from __future__ import annotations

import shutil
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
