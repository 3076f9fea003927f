"""Nothing lost, no foreign bytes: exports never delete a dataset or a stranger's folder; user HDRIs,
staged members and shard entries are checked before they are trusted.

Each test reproduces a hostile case that got through before its fix. Datasets come from the
z-buffer writer (`synthetic`, copied per test) or the fake renderer of test_hostile_data; no engine.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tarfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_hostile_data import fake_members, make_recipe, shard
from test_hostile_data import fake_render as fake_render  # a fixture, used by name

from generator.cli import main
from generator.dataset import integrity
from generator.dataset.layout import sha256_file
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.shards import CorruptShardError, read_tar_samples
from generator.dataset.staging import STAGED_SHA256, Staging
from generator.dataset.verify import verify
from generator.export import EXPORTERS
from generator.export.folder import OUTPUT_MARKER, prepare_folder
from generator.image_codecs import decode_png, write_exr
from generator.recipe import RecipeError, recipe_from_dict
from generator.run import pipeline
from generator.scene.assets import DatasetStore
from generator.scene.sampling import sample_scene
from generator.scene.set import environments
from generator.train.loader import iter_samples

FORMATS = sorted(EXPORTERS)


@pytest.fixture
def dataset(synthetic, tmp_path) -> Path:
    """A private copy of the synthetic tiny dataset (every member the exporters need)."""
    return Path(shutil.copytree(synthetic[1], tmp_path / "ds"))


def tree(root: Path) -> dict[str, str]:
    """Every file under `root` with its sha256: the proof that nothing was lost or changed."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# ----------------------------------------------------------------- an export never deletes data


@pytest.mark.parametrize("fmt", FORMATS)
def test_an_export_never_targets_the_dataset_or_a_strangers_folder(dataset, tmp_path, fmt, capsys):
    before = tree(dataset)
    stranger = tmp_path / "thesis"
    stranger.mkdir()
    (stranger / "thesis.tex").write_text("keep")
    for out in (dataset, dataset / ".opacify" / "sub", dataset / "shards", tmp_path, stranger):
        assert main(["export", str(dataset), "--format", fmt, str(out), "--overwrite"]) == 2, out
        err = capsys.readouterr().err
        assert "refusing" in err or "the input" in err, err
    assert tree(dataset) == before
    assert (stranger / "thesis.tex").read_text() == "keep"
    assert not (dataset / ".opacify" / "sub").exists()


def test_an_earlier_export_is_replaced_and_a_marker_elsewhere_proves_nothing(dataset, tmp_path, capsys):
    out = tmp_path / "export"
    assert main(["export", str(dataset), "--format", "nerf", str(out)]) == 0
    assert json.loads((out / OUTPUT_MARKER).read_text())["format"] == "nerf"
    (out / "stale.txt").write_text("from the last export")
    assert main(["export", str(dataset), "--format", "nerf", str(out)]) == 2  # not empty, no --overwrite
    assert main(["export", str(dataset), "--format", "nerf", str(out), "--overwrite"]) == 0
    assert not (out / "stale.txt").exists()
    # a marker inside the dataset does not make the dataset an export
    shutil.copy(out / OUTPUT_MARKER, dataset / OUTPUT_MARKER)
    assert main(["export", str(dataset), "--format", "nerf", str(dataset), "--overwrite"]) == 2
    assert (dataset / "manifest.json").is_file()


def test_the_benchmark_folder_guard_protects_its_inputs(tmp_path):
    data, real, out = tmp_path / "ds", tmp_path / "real", tmp_path / "run"
    data.mkdir(), real.mkdir()
    (data / "manifest.json").write_text("{}")
    for target in (data, real, data / "benchmark", tmp_path):
        with pytest.raises(FileExistsError):
            prepare_folder(target, True, source=[data, real], format="benchmark", resume=True)
    assert (data / "manifest.json").is_file()
    prepare_folder(out, False, source=[data, real], format="benchmark", resume=True)
    (out / "checkpoint.pt").write_bytes(b"x")
    prepare_folder(out, False, source=[data, real], format="benchmark", resume=True)  # resumes: kept
    assert (out / "checkpoint.pt").exists()
    (out / OUTPUT_MARKER).unlink()  # a folder Opacify did not make: neither resumed into nor deleted
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match="not an Opacify"):
            prepare_folder(out, overwrite, source=[data, real], format="benchmark", resume=True)
    assert (out / "checkpoint.pt").exists()


# ---------------------------------------------------------------- user HDRIs decoded before use


def hdri_folder(tmp_path: Path, good: bool = True) -> Path:
    folder = tmp_path / "hdris"
    folder.mkdir()
    (folder / "empty.exr").write_bytes(b"")
    (folder / "garbage.hdr").write_bytes(b"#?RADIANCE\nthis is not pixels\n" * 4)
    os.symlink("/etc/passwd", folder / "passwd.hdr")
    outside = tmp_path / "elsewhere.exr"
    write_exr(outside, {"RGB": np.full((4, 8, 3), 0.5, np.float32)})
    os.symlink(outside, folder / "outside.exr")
    if good:
        write_exr(folder / "sky.exr", {"RGB": np.full((8, 16, 3), 0.5, np.float32)})
    return folder


def folder_recipe(folder: Path):
    return recipe_from_dict(
        {
            "seed": 3,
            "samples": 2,
            "render": {"width": 16, "height": 12, "samples": 1},
            "environment": {"blender_weight": 0, "procedural_weight": 0, "folders": [str(folder)]},
        }
    )


def test_undecodable_or_escaping_hdris_are_skipped_with_a_warning_naming_them(tmp_path):
    folder = hdri_folder(tmp_path)
    with pytest.warns(RuntimeWarning) as caught:
        usable = environments.folder_hdris([folder])
    assert usable == (folder / "sky.exr",)
    said = "\n".join(str(w.message) for w in caught)
    for name in ("empty.exr", "garbage.hdr", "passwd.hdr", "outside.exr"):
        assert name in said, said
    assert "outside the folder" in said and "empty file" in said

    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for scene in range(4):
            sample_scene(folder_recipe(folder), scene, DatasetStore(out))
    copies = list((out / "environments").iterdir())
    assert copies and all(p.read_bytes() == (folder / "sky.exr").read_bytes() for p in copies)


def test_a_folder_without_a_usable_hdri_fails_before_any_render(tmp_path, fake_render, capsys):
    folder = hdri_folder(tmp_path, good=False)
    recipe = folder_recipe(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(RecipeError, match="environment.folders"):
            pipeline.run(recipe, tmp_path / "out")
    assert fake_render == []
    assert not (tmp_path / "out" / "environments").exists()
    path = tmp_path / "r.yaml"
    path.write_text(json.dumps(recipe.model_dump(mode="json")))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "environment.folders" in err and "garbage.hdr" in err, err


# ------------------------------------------------------------- staged members are regular, decoded


def test_a_staged_link_with_a_re_signed_checksum_is_rendered_again_not_packed(tmp_path, fake_render):
    recipe = make_recipe()
    plan = shard_plans(recipe)[0]
    staging = Staging(tmp_path, plan)
    for i, key in zip(plan.indices, plan_keys(plan), strict=True):
        staging.put(key, fake_members(recipe, i))
    victim = staging.dir / plan_keys(plan)[0]
    (victim / "transparent.png").unlink()
    os.symlink("/etc/passwd", victim / "transparent.png")
    sums = json.loads((victim / STAGED_SHA256).read_text())
    sums["transparent.png"] = hashlib.sha256(Path("/etc/passwd").read_bytes()).hexdigest()
    (victim / STAGED_SHA256).write_text(json.dumps(sums))
    assert "not a regular file" in staging.damage(plan_keys(plan)[0])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.run(recipe, tmp_path)
    assert plan_keys(plan)[0] in fake_render  # rendered again
    passwd = Path("/etc/passwd").read_bytes()
    for sample in read_tar_samples(shard(tmp_path, 0)):
        assert sample["transparent.png"] != passwd
        decode_png(sample["transparent.png"])
    assert verify(tmp_path) == []


def test_staged_bytes_that_do_not_decode_are_not_packed_even_when_re_signed(tmp_path):
    recipe = make_recipe()
    plan = shard_plans(recipe)[0]
    staging, key = Staging(tmp_path, plan), plan_keys(plan)[0]
    members = fake_members(recipe, 0)
    members["transparent.png"] = b"\x89PNG not really"
    staging.put(key, members)  # put signs whatever it is given
    assert "does not decode as PNG" in staging.damage(key)
    assert not staging.intact(key)


# ---------------------------------------------------------------- one rule for every tar entry


def add_entry(path: Path, info: tarfile.TarInfo, data: bytes | None = None) -> None:
    """Rewrite shard `path` with one more entry, then re-sign it in the dataset's manifest."""
    with tarfile.open(path) as tar:
        entries = [(m, tar.extractfile(m).read() if m.isreg() else None) for m in tar.getmembers()]
    stream = io.BytesIO()
    with tarfile.open(fileobj=stream, mode="w", format=tarfile.GNU_FORMAT) as tar:
        for m, payload in [*entries, (info, data)]:
            tar.addfile(m, io.BytesIO(payload) if payload is not None else None)
    path.write_bytes(stream.getvalue())
    manifest_path = path.parent.parent / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    entry = next(s for s in manifest["shards"] if s["name"] == path.name)
    entry.update(sha256=sha256_file(path), bytes=path.stat().st_size)
    manifest_path.write_text(json.dumps(manifest))


def foreign_entry(kind: str, key: str, cap: int) -> tuple[tarfile.TarInfo, bytes | None]:
    info = tarfile.TarInfo(f"{key}.extra.png" if kind != "directory" else f"{key}.dir")
    if kind == "symlink":
        info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
    elif kind == "hardlink":
        info.type, info.linkname = tarfile.LNKTYPE, f"{key}.meta.json"
    elif kind == "directory":
        info.type = tarfile.DIRTYPE
    elif kind == "device":
        info.type, info.devmajor, info.devminor = tarfile.CHRTYPE, 1, 3
    else:  # oversize: one byte over the member cap of the sample's size
        info.size = cap + 1
        return info, b"\0" * info.size
    return info, None


WHY = {
    "symlink": "a symbolic link",
    "hardlink": "a hard link",
    "directory": "a directory",
    "device": "a device",
    "oversize": "cap of a member",
}


@pytest.mark.parametrize("kind", list(WHY))
def test_links_devices_directories_and_oversize_members_fail_verify_every_reader_and_export(
    dataset, tmp_path, kind, capsys
):
    manifest = json.loads((dataset / "manifest.json").read_text())
    render = manifest["recipe"]["render"]
    cap = integrity.member_cap(render["width"], render["height"])
    path = dataset / manifest["shards"][0]["path"]
    add_entry(path, *foreign_entry(kind, manifest["shards"][0]["keys"][0], cap))

    problems = verify(dataset)
    assert any(WHY[kind] in p for p in problems), problems
    assert main(["verify", str(dataset)]) == 1
    with pytest.raises(CorruptShardError, match=WHY[kind]):
        list(read_samples(dataset))
    with pytest.raises(Exception, match=WHY[kind]):
        list(iter_samples(dataset, ("transparent",)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        skipped = list(read_samples(dataset, on_error="skip"))
    assert {s["__key__"] for s in skipped}.isdisjoint(manifest["shards"][0]["keys"])
    capsys.readouterr()
    for fmt in FORMATS:
        assert main(["export", str(dataset), "--format", fmt, str(tmp_path / f"x-{fmt}")]) == 2, fmt
        assert WHY[kind] in capsys.readouterr().err, fmt


def test_the_member_cap_follows_the_sample_size():
    assert integrity.member_cap(16, 12) == integrity.MEMBER_CAP_CHANNELS * 4 * 16 * 12 + integrity.MEMBER_CAP_SLACK
    assert integrity.member_cap(640, 480) < 700_000_000  # the 700 MB member of a 640x480 dataset is refused


# ------------------------------------------------------------ corruption is never blessed or ignored


def rewrite_member(path: Path, name: str, change) -> None:
    """Rewrite shard `path` with entry `name`'s bytes replaced by change(bytes); headers stay consistent."""
    with tarfile.open(path) as tar:
        entries = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    stream = io.BytesIO()
    with tarfile.open(fileobj=stream, mode="w") as tar:
        for m, data in entries:
            data = change(data) if m.name == name else data
            m.size = len(data)
            tar.addfile(m, io.BytesIO(data))
    path.write_bytes(stream.getvalue())


def said(capsys) -> str:
    """What a command printed (the console writes to stderr), rich's line wrapping undone."""
    captured = capsys.readouterr()
    return " ".join((captured.out + captured.err).split())


def edit_k(data: bytes) -> bytes:
    meta = json.loads(data)
    meta["K"][0][0] += 1.0  # one digit of fx
    return json.dumps(meta).encode()


def recipe_file(dataset: Path, tmp_path: Path) -> Path:
    path = tmp_path / "q.yaml"
    path.write_text(json.dumps(json.loads((dataset / "manifest.json").read_text())["recipe"]))
    return path


@pytest.mark.parametrize("lost", ["records", "state"])
def test_a_rebuild_quarantines_a_shard_whose_bytes_differ_from_the_manifest(dataset, tmp_path, lost, capsys):
    manifest = json.loads((dataset / "manifest.json").read_text())
    first = manifest["shards"][0]
    rewrite_member(dataset / first["path"], f"{first['keys'][0]}.meta.json", edit_k)
    shutil.rmtree(dataset / ".opacify" / ("shards" if lost == "records" else ""))
    args = ["verify", str(dataset), "--rebuild-manifest"] + (
        ["--recipe", str(recipe_file(dataset, tmp_path))] * (lost == "state")
    )
    assert main(args) == 0
    assert "damaged shard moved aside" in said(capsys)
    rebuilt = json.loads((dataset / "manifest.json").read_text())
    assert first["name"] not in [s["name"] for s in rebuilt["shards"]] and rebuilt["quarantined"]
    assert first["keys"][0] not in {s["__key__"] for s in read_samples(dataset)}


def test_where_no_digest_survives_a_rebuild_checks_meta_against_the_recipe(dataset, tmp_path, capsys):
    manifest = json.loads((dataset / "manifest.json").read_text())
    first = manifest["shards"][0]
    recipe = recipe_file(dataset, tmp_path)
    rewrite_member(dataset / first["path"], f"{first['keys'][0]}.meta.json", edit_k)
    shutil.rmtree(dataset / ".opacify")
    (dataset / "manifest.json").unlink()
    assert main(["verify", str(dataset), "--rebuild-manifest", "--recipe", str(recipe)]) == 2
    err = capsys.readouterr().err
    assert "does not match the data" in err and "meta.json K" in err, err
    assert not (dataset / "manifest.json").exists()


def test_an_unchanged_dataset_rebuilt_without_digests_says_what_it_checked(dataset, tmp_path, capsys):
    recipe = recipe_file(dataset, tmp_path)
    shutil.rmtree(dataset / ".opacify")
    (dataset / "manifest.json").unlink()
    assert main(["verify", str(dataset), "--rebuild-manifest", "--recipe", str(recipe)]) == 0
    out = said(capsys)
    assert "no digest survived" in out and "ok: every shard" in out


def test_a_run_re_renders_a_truncated_shard_instead_of_trusting_complete(tmp_path, fake_render):
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    path = shard(tmp_path, 0)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    fake_render.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        summary = pipeline.run(recipe, tmp_path)
    assert summary.rendered >= 1 and set(fake_render) <= set(plan_keys(shard_plans(recipe)[0]))
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] and verify(tmp_path) == []


def test_a_run_re_packs_a_shard_changed_in_place_after_its_record(tmp_path, fake_render):
    recipe = make_recipe()
    pipeline.run(recipe, tmp_path)
    path = shard(tmp_path, 1)
    data = bytearray(path.read_bytes())
    data[600] ^= 0xFF  # same size, other bytes
    path.write_bytes(bytes(data))
    fake_render.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.run(recipe, tmp_path)
    assert fake_render and verify(tmp_path) == []


MANIFEST_LIES = {
    "count": lambda m: m["shards"][0].update(count=99),
    "samples": lambda m: m.update(samples=1000),
    "planned": lambda m: m.update(planned_samples=2),
    "dropped_last_shard": lambda m: m.update(shards=m["shards"][:-1]),
    "dropped_and_recounted": lambda m: m.update(
        shards=m["shards"][:-1], samples=sum(s["count"] for s in m["shards"][:-1])
    ),
    "sha256": lambda m: m["shards"][0].update(sha256="0" * 64),
}


@pytest.mark.parametrize("lie", list(MANIFEST_LIES))
def test_verify_checks_the_manifests_own_arithmetic(tmp_path, fake_render, lie, capsys):
    pipeline.run(make_recipe(), tmp_path)
    path = tmp_path / "manifest.json"
    manifest = json.loads(path.read_text())
    MANIFEST_LIES[lie](manifest)
    path.write_text(json.dumps(manifest))
    assert verify(tmp_path), lie
    assert main(["verify", str(tmp_path)]) == 1


def test_verify_names_files_the_manifest_does_not_and_what_would_be_read_twice(tmp_path, fake_render):
    pipeline.run(make_recipe(), tmp_path)
    assert verify(tmp_path) == []
    shutil.copy(shard(tmp_path, 0), shard(tmp_path, 7))
    shutil.copy(shard(tmp_path, 0), tmp_path / "shards" / "unknown.tar")
    (tmp_path / "shards" / "notes.txt").write_text("stray")
    problems = verify(tmp_path)
    said = "\n".join(problems)
    assert "shards/train-000007.tar" in said and "shards/unknown.tar" in said and "shards/notes.txt" in said
    assert sum("3 sample(s) twice" in p for p in problems) == 2, problems
