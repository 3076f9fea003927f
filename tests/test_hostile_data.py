"""Damaged or hostile data never becomes (or escapes) a dataset.

Rebuilding a manifest decodes every member and quarantines damaged tars instead of blessing them;
missing samples are re-planned; a recipe that disagrees with the data is refused; damaged staging
is re-rendered; keys and paths read from a dataset cannot leave its folder (or an export's); storage
and malformed-manifest errors are one line with exit 3 / 2. Most tests use a fake renderer (no bpy);
the `render`-marked ones use a real tiny Cycles dataset.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import tarfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_faults import flip_in_sample

from generator.cli import main
from generator.dataset import integrity, layout
from generator.dataset.layout import QUARANTINE, STATE, sha256_file
from generator.dataset.manifest import read_manifest
from generator.dataset.plan import shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.rebuild import rebuild_manifest
from generator.dataset.shards import CorruptShardError, read_tar_samples, tar_bytes
from generator.dataset.staging import STAGED_SHA256, Staging, restage_existing
from generator.dataset.verify import verify
from generator.image_codecs import encode_png, exr_bytes
from generator.recipe import recipe_from_dict
from generator.run import pipeline
from generator.run import worker as worker_mod
from generator.scene import assets
from generator.scene.assets import DatasetStore
from generator.storage import DatasetError, StorageError, asset_path

WIDTH, HEIGHT = 16, 12
RECIPE = {
    "name": "hostile",
    "seed": 5,
    "samples": 6,
    "samples_per_shard": 3,
    "outputs": ["transparent", "depth"],
    "render": {"width": WIDTH, "height": HEIGHT, "samples": 1},
}


def make_recipe(**extra):
    data = {**RECIPE, **extra}
    return recipe_from_dict(data)


def fake_members(recipe, index: int) -> dict[str, bytes]:
    """What the pipeline stages for sample `index`: decodable members and a meta.json that agrees with the recipe."""
    from generator.scene.description import sample_key

    scene, view = divmod(index, recipe.views_per_scene)
    rng = np.random.default_rng(index)
    w, h = recipe.render.width, recipe.render.height
    meta = {
        "key": sample_key(scene, view),
        "index": index,
        "scene_index": scene,
        "view_index": view,
        "seed": recipe.seed,
        "width": w,
        "height": h,
        "scene": {"dropped": []},
    }
    return {
        "transparent.png": encode_png(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)),
        "depth.exr": exr_bytes({"Z": rng.uniform(0.1, 1, (h, w)).astype(np.float32)}),
        "meta.json": json.dumps(meta).encode(),
    }


class FakeRenderer:
    device_used = "cpu"

    def close(self):
        pass


@pytest.fixture
def fake_render(monkeypatch):
    """pipeline.run without Blender: every render returns fake_members; the keys rendered are recorded."""
    rendered = []

    def render_sample(self, scene_index, view_index):
        index = scene_index * self.recipe.views_per_scene + view_index
        members = fake_members(self.recipe, index)
        rendered.append(json.loads(members["meta.json"])["key"])
        return rendered[-1], members

    monkeypatch.setattr(worker_mod, "make_renderer", lambda *a, **k: FakeRenderer())
    monkeypatch.setattr(worker_mod.Worker, "render_sample", render_sample)
    return rendered


def keys(n):
    return [f"s{i:07d}_v000" for i in range(n)]


def shard(root: Path, n: int) -> Path:
    return root / "shards" / f"train-{n:06d}.tar"


def quarantined(root: Path) -> list[str]:
    folder = root / QUARANTINE
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


def set_byte(path: Path, key: str, member: str, value: int) -> None:
    """Overwrite one byte in the payload of `key`.`member` (tar headers stay valid)."""
    with tarfile.open(path) as tar:
        info = tar.getmember(f"{key}.{member}")
    data = bytearray(path.read_bytes())
    data[info.offset_data + 2] = value
    path.write_bytes(bytes(data))


# -------------------------------------------------------------------------------- rebuild decodes first


def test_rebuild_quarantines_a_bit_flipped_png_instead_of_blessing_it(tmp_path, fake_render):
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    flip_in_sample(shard(tmp_path, 1), "s0000004_v000", "transparent.png")
    assert (
        integrity.member_problem("transparent.png", read_tar_samples(shard(tmp_path, 1))[1]["transparent.png"])
        is not None
    )

    manifest = rebuild_manifest(tmp_path)
    assert [s["name"] for s in manifest["shards"]] == ["train-000000.tar"]  # shard 1 not blessed
    assert manifest["quarantined"] == [f"{QUARANTINE}/train-000001.tar"]
    assert quarantined(tmp_path) == ["train-000001.tar"] and not shard(tmp_path, 1).exists()
    assert not (tmp_path / STATE / "shards" / "train-000001.json").exists()
    staging = Staging(tmp_path, shard_plans(recipe)[1])
    assert [staging.intact(k) for k in keys(6)[3:]] == [True, False, True]  # whole samples kept for the run
    assert verify(tmp_path) == []

    fake_render.clear()
    summary = pipeline.run(recipe, tmp_path)
    assert fake_render == ["s0000004_v000"] and (summary.rendered, summary.resumed) == (1, 2)
    assert read_manifest(tmp_path)["complete"] and verify(tmp_path) == []


def test_rebuild_survives_a_non_utf8_byte_in_meta_json(tmp_path, fake_render, capsys):
    # a non-UTF-8 meta.json is damage to quarantine, not a UnicodeDecodeError crash
    pipeline.run(make_recipe(), tmp_path)
    set_byte(shard(tmp_path, 0), "s0000001_v000", "meta.json", 0xFF)
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 0
    err = capsys.readouterr().err
    assert "quarantine" in err and "Traceback" not in err
    assert quarantined(tmp_path) == ["train-000000.tar"]
    assert [s["name"] for s in read_manifest(tmp_path)["shards"]] == ["train-000001.tar"]


def test_verify_names_an_undecodable_member_even_when_the_sha256_was_blessed(tmp_path, fake_render):
    # a manifest rebuilt from corrupt bytes (as an older rebuild did) still fails verify
    manifest_path = tmp_path / "manifest.json"
    pipeline.run(make_recipe(), tmp_path)
    path = shard(tmp_path, 1)
    flip_in_sample(path, "s0000005_v000", "transparent.png")
    manifest = json.loads(manifest_path.read_text())
    manifest["shards"][1]["sha256"] = sha256_file(path)  # what a rebuild that trusts the bytes writes
    manifest_path.write_text(json.dumps(manifest))
    problems = verify(tmp_path)
    assert problems == [
        "manifest.json: train-000001.tar sha256 differ from its record",
        problems[1],
    ], problems
    assert problems[1].startswith("train-000001.tar/s0000005_v000: damaged sample")
    assert "transparent.png does not decode as PNG" in problems[1]


# ---------------------------------------------------------------------- lost samples are re-planned


def test_half_a_shard_rebuilt_then_run_renders_what_was_lost(tmp_path, fake_render, capsys):
    # samples lost with half a shard are rendered again, not reported "done: 0 rendered", exit 0
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    path = shard(tmp_path, 0)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 0
    manifest = read_manifest(tmp_path)
    assert manifest["samples"] == 3 and not manifest["complete"] and manifest["failures"] == []

    fake_render.clear()
    summary = pipeline.run(recipe, tmp_path)
    assert summary.rendered >= 1 and summary.rendered + summary.resumed == 3 and summary.failed == 0
    assert set(fake_render) <= set(keys(3))  # only what the cut lost
    final = read_manifest(tmp_path)
    assert final["complete"] and final["samples"] == 6 and verify(tmp_path) == []


def test_keys_absent_from_a_whole_tar_are_not_recorded_as_failures(tmp_path, fake_render):
    # absent = not done (re-rendered), never "failed"
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    path = shard(tmp_path, 1)
    samples = [s for s in read_tar_samples(path) if s["__key__"] != "s0000004_v000"]
    path.write_bytes(tar_bytes(samples))
    shutil.rmtree(tmp_path / STATE / "shards")
    (tmp_path / "manifest.json").unlink()  # with it, the tar's changed sha256 would quarantine the shard
    manifest = rebuild_manifest(tmp_path)
    assert manifest["failures"] == [] and manifest["samples"] == 3
    fake_render.clear()
    summary = pipeline.run(recipe, tmp_path)
    assert fake_render == ["s0000004_v000"] and summary.failed == 0
    assert read_manifest(tmp_path)["complete"]


def test_restaging_a_truncated_tar_keeps_its_whole_samples(tmp_path, fake_render):
    # restage_existing reads what is whole and does not crash on the cut
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    path = shard(tmp_path, 1)
    path.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.7)])
    plan = shard_plans(recipe)[1]
    staging = Staging(tmp_path, plan)
    restaged = restage_existing(tmp_path, plan, staging)
    assert 1 <= restaged <= 2 and all(staging.intact(k) for k in keys(3 + restaged)[3:])


# ------------------------------------------------------------------------- a recipe that disagrees


def test_rebuild_refuses_a_recipe_that_disagrees_with_the_samples(tmp_path, fake_render, capsys):
    # refused, not exit 0 with the manifest rewritten for 12 samples at 320x240
    pipeline.run(make_recipe(samples=8, samples_per_shard=2), tmp_path)
    shutil.rmtree(tmp_path / STATE)
    (tmp_path / "manifest.json").unlink()
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(
        yaml.safe_dump(
            {**RECIPE, "samples": 12, "samples_per_shard": 3, "render": {"width": 320, "height": 240, "samples": 1}}
        )
    )
    assert main(["verify", str(tmp_path), "--rebuild-manifest", "--recipe", str(wrong)]) == 2
    err = capsys.readouterr().err
    assert "does not match the data" in err and "width" in err and "Traceback" not in err
    assert not (tmp_path / "manifest.json").exists() and quarantined(tmp_path) == []

    fewer = tmp_path / "fewer.yaml"  # right size, fewer samples: 4 of 8 tars would drop out
    fewer.write_text(yaml.safe_dump({**RECIPE, "samples": 4, "samples_per_shard": 2}))
    assert main(["verify", str(tmp_path), "--rebuild-manifest", "--recipe", str(fewer)]) == 2
    assert "not in the recipe's plan" in capsys.readouterr().err

    right = tmp_path / "right.yaml"
    right.write_text(yaml.safe_dump({**RECIPE, "samples": 8, "samples_per_shard": 2}))
    assert main(["verify", str(tmp_path), "--rebuild-manifest", "--recipe", str(right)]) == 0
    assert read_manifest(tmp_path)["samples"] == 8
    assert (tmp_path / STATE / "recipe.json").exists()  # a run can resume after the rebuild


# ---------------------------------------------------------------------- damaged staging is re-rendered


def test_damaged_staged_samples_are_rendered_again_not_packed(tmp_path, fake_render):
    # damaged staged samples are rendered again, not "3 resumed, 0 failed" with the damage packed
    recipe = make_recipe(samples=3)
    plan = shard_plans(recipe)[0]
    staging = Staging(tmp_path, plan)
    for i, key in enumerate(keys(3)):
        staging.put(key, fake_members(recipe, i))
    meta = json.loads((staging.dir / "s0000000_v000" / "meta.json").read_text())
    (staging.dir / "s0000000_v000" / "meta.json").write_text(json.dumps({**meta, "width": 999}))
    png = staging.dir / "s0000001_v000" / "transparent.png"
    png.write_bytes(png.read_bytes()[:20])
    (staging.dir / "s0000002_v000" / "depth.exr").unlink()

    summary = pipeline.run(recipe, tmp_path)
    assert summary.resumed == 0 and summary.rendered == 3 and fake_render == keys(3)
    assert verify(tmp_path) == []
    packed = {s["__key__"]: s for s in read_tar_samples(shard(tmp_path, 0))}
    assert packed["s0000000_v000"]["meta.json"] == fake_members(recipe, 0)["meta.json"]
    assert packed["s0000001_v000"]["transparent.png"] == fake_members(recipe, 1)["transparent.png"]
    assert "depth.exr" in packed["s0000002_v000"]


def test_staging_samples_discards_a_sample_damaged_after_the_check(tmp_path):
    # the packing step itself re-checks
    recipe = make_recipe(samples=2)
    staging = Staging(tmp_path, shard_plans(recipe)[0])
    for i, key in enumerate(keys(2)):
        staging.put(key, fake_members(recipe, i))
    (staging.dir / "s0000001_v000" / "extra.png").write_bytes(b"x")
    with pytest.warns(UserWarning, match="s0000001_v000"):
        assert [s["__key__"] for s in staging.samples(keys(2))] == ["s0000000_v000"]
    assert not (staging.dir / "s0000001_v000").exists()
    assert STAGED_SHA256 not in staging.samples(keys(1))[0]
    staging.put("s0000001_v000", fake_members(recipe, 1))  # replaces a damaged folder (no "Directory not empty")
    assert staging.intact("s0000001_v000")


# ---------------------------------------------------------------------------- path traversal from data


def evil_tar(path: Path, key: str, recipe) -> None:
    stream = io.BytesIO()
    with tarfile.open(fileobj=stream, mode="w") as tar:
        for name, data in fake_members(recipe, 0).items():
            info = tarfile.TarInfo(f"{key}.{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    path.write_bytes(stream.getvalue())


def test_a_hostile_key_fails_verify_and_every_reader(tmp_path, fake_render, capsys):
    # `/abs/path/EVIL` fails verify even with the manifest updated to match
    recipe = make_recipe(samples=3)
    pipeline.run(recipe, tmp_path)
    evil = str(tmp_path / "outside" / "EVIL")
    path = shard(tmp_path, 0)
    evil_tar(path, evil, recipe)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["shards"][0].update(keys=[evil], count=1, sha256=sha256_file(path))
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))

    assert main(["verify", str(tmp_path)]) == 2
    assert "is not a dataset key" in capsys.readouterr().err
    with pytest.raises(DatasetError):
        read_manifest(tmp_path)
    with pytest.raises(DatasetError):
        read_tar_samples(path)

    manifest["shards"][0]["keys"] = keys(1)  # the manifest lies: only the tar carries the key
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    problems = verify(tmp_path)
    assert any("is not <key>.<member> with a sample key" in p for p in problems), problems
    with pytest.raises(CorruptShardError, match="not a dataset key"):
        list(read_samples(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert list(read_samples(tmp_path, on_error="skip")) == []
    assert not (tmp_path / "outside").exists()


def test_export_paths_stay_inside_out(tmp_path):
    # the exporters' one guard
    out = tmp_path / "out"
    assert integrity.inside(out, "image", "s0000000_v000_o1.png") == out / "image" / "s0000000_v000_o1.png"
    for name in (str(tmp_path / "EVIL_o1.png"), "../EVIL.png", "../../x/y.npy"):
        with pytest.raises(DatasetError, match="outside the output folder"):
            integrity.inside(out / "image", name)


def test_meta_paths_are_resolved_under_the_dataset(tmp_path):
    # no absolute or '..' path from meta.json is honoured
    assert asset_path(tmp_path, "meshes/abc.ply") == tmp_path / "meshes" / "abc.ply"
    for rel in ("/etc/passwd", "../x.ply", "meshes/../../x.ply", "C:\\x.ply", ""):
        with pytest.raises(DatasetError):
            asset_path(tmp_path, rel)
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "link.ply").symlink_to("/etc/hostname")
    with pytest.raises(DatasetError):
        asset_path(tmp_path, "meshes/link.ply")


# --------------------------------------------------------------------- storage and manifest errors


def test_truncated_manifest_is_one_line_exit_2(tmp_path, fake_render, capsys):
    # info / verify print one line, not a JSONDecodeError traceback
    pipeline.run(make_recipe(samples=3), tmp_path)
    path = tmp_path / "manifest.json"
    path.write_bytes(path.read_bytes()[:100])
    for command in (
        ["info", str(tmp_path)],
        ["verify", str(tmp_path)],
        ["export", str(tmp_path), "--format", "transcg", str(tmp_path / "x")],
    ):
        assert main(command) == 2, command
        err = capsys.readouterr().err
        assert str(path) in err.replace("\n", "") and "not valid JSON" in err and "Traceback" not in err


def test_rebuild_on_a_read_only_disk_is_one_line_exit_3(tmp_path, fake_render, monkeypatch, capsys):
    # one line, not an OSError traceback
    pipeline.run(make_recipe(samples=3), tmp_path)

    def read_only(path, data):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(layout, "write_json_atomic", read_only)
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 3
    err = capsys.readouterr().err.replace("\n", "")
    assert err.startswith("storage error") and "Read-only file system" in err
    assert str(tmp_path / STATE / "shards" / "train-000000.json") in err


def test_disk_full_writing_a_mesh_or_environment_names_the_path(tmp_path, monkeypatch):
    # the StorageError of a full disk names the path (the OSError alone names none)
    import trimesh

    from generator.scene.objects import meshes

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(meshes.os, "replace", full)
    store = DatasetStore(tmp_path)
    box = trimesh.creation.box()
    with pytest.raises(StorageError, match="No space left") as caught:
        store.mesh(box, np.zeros(len(box.faces), np.uint8))
    assert str(tmp_path / "meshes") in str(caught.value)

    monkeypatch.setattr(assets, "materialize_procedural", full)
    with pytest.raises(StorageError) as caught:
        store.environment({"kind": "sky"})
    assert str(tmp_path / "environments") in str(caught.value)


def test_add_on_a_full_disk_is_one_line_exit_3(synthetic, tmp_path, monkeypatch, capsys):
    # one line with exit 3, not a StorageError traceback with exit 1
    _, root, _ = synthetic
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    assert main(["add", str(copy), "--outputs", "plane_distance"]) == 3
    err = capsys.readouterr().err.replace("\n", "")
    assert "storage error" in err and "No space left" in err and str(copy / "shards") in err
    assert "Traceback" not in err
    assert verify(copy) == []  # nothing half-written


# ------------------------------------------------------ real renders: damaged, lost and hostile data


@pytest.mark.render
def test_rendered_dataset_flipped_png_rebuilt_and_rerendered(tmp_path):
    # a flipped byte and a lost sample on a real Cycles dataset: the damaged sample is re-rendered
    recipe = recipe_from_dict(
        {
            "name": "tiny-hostile",
            "seed": 11,
            "samples": 2,
            "samples_per_shard": 2,
            "render": {"width": 32, "height": 24, "samples": 2},
            "transparent": {"count": [1, 1]},
            "distractors": {"count": 0},
        }
    )
    pipeline.run(recipe, tmp_path)
    flip_in_sample(shard(tmp_path, 0), "s0000001_v000", "transparent.png")
    manifest = rebuild_manifest(tmp_path)
    assert manifest["shards"] == [] and quarantined(tmp_path) == ["train-000000.tar"]
    summary = pipeline.run(recipe, tmp_path)
    assert summary.rendered == 1 and summary.resumed == 1
    assert read_manifest(tmp_path)["complete"] and verify(tmp_path) == []


@pytest.mark.render
def test_rendered_dataset_hostile_key_and_mesh_path_cannot_escape(rendered, tmp_path, capsys):
    # path traversal on a real dataset: a hostile key must not make controlnet write /abs/path/EVIL_o1.png outside OUT
    _, root, _ = rendered
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    manifest = read_manifest(copy)
    entry = manifest["shards"][0]
    path = copy / entry["path"]
    samples = read_tar_samples(path)
    evil = str(tmp_path / "outside" / "EVIL")
    samples[0]["__key__"] = evil
    path.write_bytes(tar_bytes(samples))
    entry.update(keys=[evil, *entry["keys"][1:]], sha256=sha256_file(path))
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert main(["verify", str(copy)]) == 2
    assert main(["export", str(copy), "--format", "controlnet", str(tmp_path / "out")]) == 2
    assert "not a dataset key" in capsys.readouterr().err
    assert not (tmp_path / "outside").exists()

    # a meta.json naming a mesh outside the dataset: the BOP export refuses it
    shutil.rmtree(copy)
    shutil.copytree(root, copy)
    path = copy / manifest["shards"][0]["path"]
    samples = read_tar_samples(path)
    meta = json.loads(samples[0]["meta.json"])
    target = next(o for o in meta["objects"] if o["category"] not in ("table", "marker_plate"))
    target["mesh"] = "../../../../../../etc/hostname"
    samples[0]["meta.json"] = json.dumps(meta).encode()
    path.write_bytes(tar_bytes(samples))
    shutil.rmtree(copy / STATE / "shards")  # no digest survives: the edited tar is taken as it is
    (copy / "manifest.json").unlink()
    assert rebuild_manifest(copy)["complete"]
    assert main(["export", str(copy), "--format", "bop", str(tmp_path / "bop")]) == 2
    assert "is not a dataset path" in capsys.readouterr().err


def test_rebuild_refuses_changed_bytes_that_still_decode(tmp_path, fake_render):
    # a value flip in an uncompressed EXR decodes fine; the recorded digest catches it
    pipeline.run(make_recipe(), tmp_path)
    flip_in_sample(shard(tmp_path, 1), "s0000005_v000", "depth.exr")
    (tmp_path / "manifest.json").unlink()
    manifest = rebuild_manifest(tmp_path)
    assert [s["name"] for s in manifest["shards"]] == ["train-000000.tar"]
    assert quarantined(tmp_path) == ["train-000001.tar"]


def test_url_rebuild_quarantines_and_a_truncated_url_manifest_is_one_line(tmp_path, fake_render, capsys):
    # damaged shards, lost samples and a truncated manifest through fsspec (generator.dataset.target.Target)
    import uuid

    import fsspec

    pipeline.run(make_recipe(), tmp_path)
    flip_in_sample(shard(tmp_path, 1), "s0000004_v000", "transparent.png")
    url = f"memory://hostile-{uuid.uuid4().hex}"
    fs = fsspec.filesystem("memory")
    for path in sorted(p for p in tmp_path.rglob("*") if p.is_file()):
        fs.pipe(f"{url}/{path.relative_to(tmp_path).as_posix()}", path.read_bytes())

    manifest = rebuild_manifest(url)
    assert [s["name"] for s in manifest["shards"]] == ["train-000000.tar"] and not manifest["complete"]
    assert fs.exists(f"{url}/{QUARANTINE}/train-000001.tar")
    assert not fs.exists(f"{url}/shards/train-000001.tar")
    assert not fs.exists(f"{url}/{STATE}/shards/train-000001.json")
    assert verify(url) == []

    fs.pipe(f"{url}/manifest.json", fs.cat_file(f"{url}/manifest.json")[:50])
    assert main(["info", url]) == 2
    err = capsys.readouterr().err
    assert "manifest.json is not valid JSON" in err and "Traceback" not in err


def test_add_on_a_damaged_meta_json_is_one_line_exit_2(synthetic, tmp_path, capsys):
    # `opacify add` prints one line, not a UnicodeDecodeError traceback
    _, root, _ = synthetic
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    key = read_manifest(copy)["shards"][0]["keys"][0]
    set_byte(shard(copy, 0), key, "meta.json", 0xFF)
    before = shard(copy, 0).read_bytes()
    assert main(["add", str(copy), "--outputs", "plane_distance"]) == 2
    err = capsys.readouterr().err.replace("\n", "")
    assert f"train-000000.tar/{key}: meta.json is damaged" in err and "--rebuild-manifest" in err
    assert "Traceback" not in err
    assert shard(copy, 0).read_bytes() == before  # nothing rewritten


def test_rebuild_manifest_waits_for_no_writer(tmp_path, fake_render, capsys):
    # a rebuild must not rewrite records and the manifest under a running writer
    from generator.dataset.lock import DatasetLock

    pipeline.run(make_recipe(), tmp_path)
    manifest = (tmp_path / "manifest.json").read_bytes()
    with DatasetLock(tmp_path, "opacify run"):
        assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 2
    assert "being written by another opacify process (opacify run" in capsys.readouterr().err.replace("\n", "")
    assert (tmp_path / "manifest.json").read_bytes() == manifest
    assert main(["verify", str(tmp_path), "--rebuild-manifest"]) == 0
    assert main(["verify", str(tmp_path / "nothing-here"), "--rebuild-manifest"]) == 2
    assert not (tmp_path / "nothing-here").exists()
