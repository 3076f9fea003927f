"""Portable asset references: meta.json names bpy's studio lights by catalog name +
sha256 and user HDRIs by the dataset's own copy, never by a path of the rendering machine; a dataset
moved to another folder (the user HDRI folder gone) still re-renders and takes `opacify add`."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import render_fixture, tiny_recipe

from generator.dataset.reader import read_samples
from generator.dataset.verify import verify
from generator.image_codecs import read_exr_bytes, write_exr
from generator.scene import sampling
from generator.scene.assets import DatasetStore, NamingStore
from generator.scene.description import EnvironmentMap, SceneDescription
from generator.scene.set import environments
from generator.storage import asset_path

SUNSET = "blender:studiolights/world/sunset.exr"


def hdr_folder(tmp_path: Path) -> Path:
    """A folder with one tiny user HDRI (an equirectangular 2:1 EXR)."""
    folder = tmp_path / "user_hdris"
    folder.mkdir()
    rows = np.linspace(0.2, 2.0, 8, dtype=np.float32)[:, None, None]
    write_exr(folder / "gradient.exr", {"RGB": np.broadcast_to(rows, (8, 16, 3)).copy()})
    return folder


def requires_studio_lights():
    if not environments.blender_hdris():
        pytest.skip("the bpy package's studio-light HDRIs are not installed")


def strings(value):
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, list):
        for v in value:
            yield from strings(v)
    elif isinstance(value, str):
        yield value


def assert_no_machine_paths(meta: dict) -> None:
    """No string of meta.json is an absolute path or mentions this machine's Python install."""
    for text in strings(meta):
        assert not text.startswith("/"), text
        assert sys.prefix not in text and "site-packages" not in text, text


# -- pure ---------------------------------------------------------------------------------------


def test_studio_light_is_a_catalog_name_with_its_hash():
    requires_studio_lights()
    recipe = tiny_recipe(environment={"blender_weight": 1.0, "procedural_weight": 0.0})
    env = sampling.sample_scene(recipe, 0, NamingStore()).environment
    assert env.source == "blender" and env.path == f"blender:studiolights/world/{env.name}"
    local = environments.resolve_environment(env, Path("/nonexistent"))
    assert local.name == env.name and env.sha256 == environments.file_sha256(local)
    assert len(env.sha256) == 64


def test_user_hdri_is_copied_into_the_dataset(tmp_path):
    folder = hdr_folder(tmp_path)
    recipe = tiny_recipe(environment={"blender_weight": 0.0, "procedural_weight": 0.0, "folders": [str(folder)]})
    root = tmp_path / "ds"
    env = sampling.sample_scene(recipe, 0, DatasetStore(root)).environment
    user_file = folder / "gradient.exr"
    assert env.source == "folder" and env.name == "gradient.exr"
    assert env.path == "environments/" + environments.file_sha256(user_file)[:16] + ".exr"
    assert (root / env.path).read_bytes() == user_file.read_bytes()
    assert env.sha256 == environments.file_sha256(user_file)
    assert sampling.sample_scene(recipe, 0, NamingStore()).environment == env  # dry runs name it the same
    shutil.rmtree(folder)  # the dataset no longer needs the user's folder
    assert environments.resolve_environment(env, root) == root / env.path


def test_meta_json_names_no_path_of_this_machine(tmp_path):
    from generator.dataset.encode import sample_meta

    requires_studio_lights()
    recipe = tiny_recipe(
        environment={
            "blender_weight": 1.0,
            "folder_weight": 1.0,
            "procedural_weight": 1.0,
            "folders": [str(hdr_folder(tmp_path))],
        }
    )
    store, sources = DatasetStore(tmp_path / "ds"), set()
    for scene in range(12):
        desc = sampling.describe(recipe, sampling.sample_scene(recipe, scene, store), 0)
        meta = sample_meta(desc, {o.id: 1 for o in desc.objects}, {}, {"renderer": "cycles"})
        assert_no_machine_paths(json.loads(json.dumps(meta)))
        sources.add(desc.environment.source)
    assert sources == {"blender", "folder", "procedural"}


def env_map(path: str, source: str = "blender", sha256: str = "") -> EnvironmentMap:
    return EnvironmentMap(source=source, name=Path(path).name, path=path, rotation_deg=0.0, strength=1.0, sha256=sha256)


def test_missing_catalog_asset_names_the_reference(monkeypatch, tmp_path):
    monkeypatch.setattr(environments, "blender_datafiles", lambda: (tmp_path,))
    with pytest.raises(environments.EnvironmentAssetError, match=f"environment {SUNSET}: .*not in the bpy package"):
        environments.resolve_environment(env_map(SUNSET), tmp_path)
    monkeypatch.setattr(environments, "blender_datafiles", lambda: ())
    with pytest.raises(environments.EnvironmentAssetError, match=f"environment {SUNSET}: the bpy package is not"):
        environments.resolve_environment(env_map(SUNSET), tmp_path)


def test_changed_asset_is_refused(tmp_path):
    requires_studio_lights()
    with pytest.raises(environments.EnvironmentAssetError, match=f"environment {SUNSET}: .*different content"):
        environments.resolve_environment(env_map(SUNSET, sha256="0" * 64), tmp_path)
    (tmp_path / "environments").mkdir()
    (tmp_path / "environments" / "a.exr").write_bytes(b"not the stored map")
    with pytest.raises(environments.EnvironmentAssetError, match="environments/a.exr: .*different content"):
        environments.resolve_environment(env_map("environments/a.exr", "folder", "1" * 64), tmp_path)


@pytest.mark.parametrize("ref", ["/etc/hosts", "environments/../../x.exr", "environments/missing.exr", ""])
def test_dataset_references_stay_inside_the_dataset(tmp_path, ref):  # no path traversal from data
    with pytest.raises(environments.EnvironmentAssetError, match="environment "):
        environments.resolve_environment(env_map(ref, "folder"), tmp_path)


def test_asset_path_refuses_escapes(tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "link").symlink_to(tmp_path)
    assert asset_path(tmp_path / "ds", "environments/a.exr") == tmp_path / "ds" / "environments" / "a.exr"
    for rel in ("/abs.exr", "../a.exr", "a/../../b", "C:\\x.exr", "link/x.exr"):
        with pytest.raises(ValueError, match="is not a dataset path"):
            asset_path(tmp_path / "ds", rel)


def test_absolute_studio_light_of_an_older_dataset_maps_to_the_catalog():
    requires_studio_lights()
    old = "/home/someone/.venv/lib/python3.11/site-packages/bpy/5.0/datafiles/studiolights/world/sunset.exr"
    assert environments.resolve_environment(env_map(old), Path(".")).name == "sunset.exr"


# -- real: render, move, re-render ------------------------------------------------------------------


@render_fixture(scope="module")
def moved(tmp_path_factory):
    """A 32x24 dataset lit by a studio light and a user HDRI, moved to another folder, the HDRI folder deleted."""
    from generator.run.pipeline import run

    requires_studio_lights()
    base = tmp_path_factory.mktemp("portable")
    folder = hdr_folder(base)
    recipe = tiny_recipe(
        name="portable",
        seed=3,
        samples=2,
        views_per_scene=1,
        samples_per_shard=2,
        render={"width": 32, "height": 24, "samples": 2, "linear_exr": True},
        environment={"blender_weight": 1.0, "folder_weight": 1.0, "procedural_weight": 0.0, "folders": [str(folder)]},
        polarization={"samples": 4},
    )
    sources = {sampling.sample_scene(recipe, i, NamingStore()).environment.source for i in range(2)}
    assert sources == {"blender", "folder"}, "the test needs one sample of each (pick another seed)"
    summary = run(recipe, base / "made")
    assert summary.failed == 0, summary.failures
    shutil.rmtree(folder)
    shutil.move(base / "made", base / "elsewhere")
    return base / "elsewhere"


def test_moved_dataset_re_renders_its_scenes(moved):
    from generator.render.cycles.session import CyclesRenderer

    samples = list(read_samples(moved))
    renderer = CyclesRenderer(moved)
    try:
        for s in samples:
            meta = json.loads(s["meta.json"])
            assert_no_machine_paths(meta)
            again = renderer.render(SceneDescription.model_validate(meta["scene"]))
            stored = read_exr_bytes(s["transparent.exr"])["RGB"]
            assert np.abs(again.transparent - stored).mean() < 1e-3 * max(stored.mean(), 1e-3)
    finally:
        renderer.close()


def test_moved_dataset_takes_opacify_add(moved, tmp_path, monkeypatch):
    pytest.importorskip("mitsuba")
    from generator.cli import main
    from generator.run.add import add_outputs

    copy = tmp_path / "copy"
    shutil.copytree(moved, copy)
    monkeypatch.setattr(environments, "blender_datafiles", lambda: ())  # a machine without bpy's studio lights
    no_bpy = r"sample s\d+_v\d+: environment blender:studiolights/world/\w+\.exr: the bpy package is not installed"
    with pytest.raises(environments.EnvironmentAssetError, match=no_bpy):
        add_outputs(copy, ["stokes"])
    assert main(["add", str(copy), "--outputs", "stokes"]) == 2  # one clear line, no traceback
    assert verify(copy) == []  # nothing rewritten
    monkeypatch.undo()
    assert main(["add", str(copy), "--outputs", "stokes"]) == 0
    assert verify(copy) == []
    for s in read_samples(copy):
        s0 = read_exr_bytes(s["stokes.exr"])["S0"]
        assert np.isfinite(s0).all() and s0.mean() > 0
