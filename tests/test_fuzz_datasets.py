"""Fuzzed datasets: every file of a small finished dataset (shard tars, manifest, shard records, recipe
state, staging records) mutated the ways disks and hostile users do: truncated, bit-flipped, re-signed,
duplicated, replaced by a link, grown past the member cap.

For every mutation: `verify` fails or the data reads back unchanged; `doctor` names a repair
whenever verify fails; `run` either restores exactly the planned keys (and verify is clean) or exits
with one line; never a traceback; nothing outside the dataset folder is written. The fake renderer
of test_hostile_data stands in for Cycles.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_hostile_data import RECIPE, make_recipe
from test_hostile_data import fake_render as fake_render  # a fixture, used by name

from generator.cli import main
from generator.dataset import integrity
from generator.dataset.doctor import diagnose
from generator.dataset.layout import sha256_file
from generator.dataset.manifest import write_manifest
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.staging import Staging
from generator.dataset.verify import verify
from generator.run import pipeline

OPS = ("truncate", "flip", "flip", "flip_late", "resign", "duplicate", "link", "oversize")  # flips: 2 offsets


def dataset_files(root: Path) -> list[str]:
    """The files a mutation may hit (locks excluded: they hold no data)."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and not p.name.startswith("lock"))


def contents(root: Path) -> dict:
    """What a trainer reads: every sample's members, by key."""
    return {s["__key__"]: {k: v for k, v in s.items() if not k.startswith("__")} for s in read_samples(root)}


def resign(root: Path, rel: str) -> None:
    """Re-sign a changed shard wherever it is signed: manifest entry and shard record."""
    path = root / rel
    digest, size = sha256_file(path), path.stat().st_size
    manifest = json.loads((root / "manifest.json").read_text())
    for entry in manifest["shards"]:
        if entry["path"] == rel:
            entry.update(sha256=digest, bytes=size)
    (root / "manifest.json").write_text(json.dumps(manifest))
    record = root / ".opacify" / "shards" / f"{Path(rel).stem}.json"
    if record.is_file():
        data = json.loads(record.read_text())
        data.update(sha256=digest, bytes=size)
        record.write_text(json.dumps(data))


def append_member(path: Path, name: str, size: int) -> None:
    with tarfile.open(path) as tar:
        entries = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    stream = io.BytesIO()
    with tarfile.open(fileobj=stream, mode="w") as tar:
        for m, data in entries:
            tar.addfile(m, io.BytesIO(data))
        info = tarfile.TarInfo(name)
        info.size = size
        tar.addfile(info, io.BytesIO(b"\0" * size))
    path.write_bytes(stream.getvalue())


def mutate(root: Path, rel: str, op: str, outside: Path, seed: int) -> bool:
    """Apply `op` to file `rel`; False when it does not apply to that file."""
    path = root / rel
    data = path.read_bytes()
    rng = np.random.default_rng(seed)
    if op == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif op in ("flip", "flip_late", "resign"):
        if not data:
            return False
        low = len(data) // 2 if op == "flip_late" else 0
        at = int(rng.integers(low, len(data)))
        path.write_bytes(data[:at] + bytes([data[at] ^ 0x5A]) + data[at + 1 :])
        if op == "resign":
            if not rel.endswith(".tar"):
                return False
            resign(root, rel)
    elif op == "duplicate":
        target = path.with_name("train-000009.tar" if rel.endswith(".tar") else f"copy-{path.name}")
        shutil.copy(path, target)
    elif op == "link":
        copy = outside / f"link-target-{path.name}"
        copy.write_bytes(data)
        path.unlink()
        os.symlink(copy, path)
    elif op == "oversize":
        if not rel.endswith(".tar"):
            return False
        manifest = json.loads((root / "manifest.json").read_text())
        key = next(s["keys"][0] for s in manifest["shards"] if s["path"] == rel)
        cap = integrity.member_cap(RECIPE["render"]["width"], RECIPE["render"]["height"])
        append_member(path, f"{key}.extra.png", cap + 1)
        resign(root, rel)
    return True


@pytest.fixture(scope="module", params=["finished", "interrupted"])
def pristine(request, tmp_path_factory):
    """A finished 6-sample dataset, or one interrupted in its second shard: that shard's tar and record
    gone, its samples staged, one of them in flight when the run died."""
    import test_hostile_data

    root = tmp_path_factory.mktemp(request.param) / "ds"
    recipe = make_recipe()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(test_hostile_data.worker_mod, "make_renderer", lambda *a, **k: test_hostile_data.FakeRenderer())
        mp.setattr(test_hostile_data.worker_mod.Worker, "render_sample", _fake_sample)
        pipeline.run(recipe, root)
    if request.param == "interrupted":
        plan = shard_plans(recipe)[1]
        (root / "shards" / f"{plan.name}.tar").unlink()
        (root / ".opacify" / "shards" / f"{plan.name}.json").unlink()
        staging = Staging(root, plan)
        for index, key in zip(plan.indices[:2], plan_keys(plan), strict=False):
            staging.put(key, test_hostile_data.fake_members(recipe, index))
        staging.begin(plan_keys(plan)[2], 0, {"pid": 1, "host": "gone", "start": "0"})
        write_manifest(root, recipe, shard_plans(recipe))
    return root


def _fake_sample(self, scene_index, view_index):
    from test_hostile_data import fake_members

    members = fake_members(self.recipe, scene_index * self.recipe.views_per_scene + view_index)
    return json.loads(members["meta.json"])["key"], members


def cases(root_files: list[str]) -> list[tuple[str, str]]:
    return [(rel, op) for rel in root_files for op in OPS]


@pytest.mark.slow
def test_every_mutation_is_caught_or_harmless_and_run_restores_the_plan(pristine, tmp_path, fake_render, capsys):
    planned = [k for p in shard_plans(make_recipe()) for k in plan_keys(p)]
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump(RECIPE))
    before = contents(pristine)
    ran, caught = 0, 0
    for n, (rel, op) in enumerate(cases(dataset_files(pristine))):
        case = tmp_path / f"case{n}"
        outside = case / "outside"
        outside.mkdir(parents=True)
        root = Path(shutil.copytree(pristine, case / "ds", symlinks=True))
        if not mutate(root, rel, op, outside, seed=n):
            shutil.rmtree(case)
            continue
        ran += 1
        outside_before = {p.name: p.read_bytes() for p in outside.iterdir()}
        where = f"{op} {rel}"
        try:
            problems = verify(root)
        except (FileNotFoundError, ValueError) as err:  # DatasetError: one line at the CLI (exit 2)
            problems = [str(err)]
        if problems:
            caught += 1
            assert diagnose(root), where
        else:
            assert contents(root) == before, f"{where}: verify says ok, but the data changed"
        capsys.readouterr()
        code = main(["run", str(recipe), "--out", str(root)])
        said = capsys.readouterr()
        assert "Traceback" not in said.out + said.err, where
        if code == 0:
            assert sorted(s["__key__"] for s in read_samples(root)) == planned, where
            left = verify(root)  # a copy the user made stays theirs to delete: verify keeps naming it
            assert all("does not name" in p for p in left) and (op == "duplicate" or not left), (where, left)
        else:
            assert code in (1, 2, 3), f"{where}: exit {code}"
            assert said.err.strip(), f"{where}: exit {code} without a word"
        assert sorted(p.name for p in case.iterdir()) == ["ds", "outside"], where
        assert {p.name: p.read_bytes() for p in outside.iterdir()} == outside_before, f"{where}: wrote outside"
        shutil.rmtree(case)
    print(f"{ran} mutations of {len(dataset_files(pristine))} files, {caught} caught by verify")
    assert ran >= 40 and caught >= 10  # staging damage is no verify failure: the data is unchanged
