"""The Blender add-on and headless batch jobs, driven through the bpy module (real Cycles renders)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import decode
from raycast import cast

from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify

pytestmark = pytest.mark.render

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "name": "tiny_batch",
    "seed": 11,
    "samples": 4,
    "samples_per_shard": 1,
    "render": {"width": 48, "height": 36, "samples": 2},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": 0},
}


@pytest.fixture
def recipe_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.fixture
def addon():
    import bpy

    import blender_addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    blender_addon.register()
    yield blender_addon
    blender_addon.unregister()


# -- extension package ---------------------------------------------------------------------------


def test_manifest_is_a_valid_extension_manifest():
    manifest = tomllib.loads((ROOT / "blender_addon" / "blender_manifest.toml").read_text())
    for key in (
        "schema_version",
        "id",
        "version",
        "name",
        "tagline",
        "maintainer",
        "type",
        "blender_version_min",
        "license",
    ):
        assert key in manifest, key
    assert manifest["type"] == "add-on" and manifest["blender_version_min"] == "4.2.0"
    assert len(manifest["tagline"]) <= 64 and not manifest["tagline"].endswith(".")
    assert all(lic.startswith("SPDX:") for lic in manifest["license"])
    assert "files" in manifest["permissions"]
    assert "bl_info" not in (ROOT / "blender_addon" / "__init__.py").read_text()


def test_addon_zip_has_manifest_at_root(tmp_path):
    import zipfile

    result = subprocess.run(
        ["make", "-s", "addon", f"DIST={tmp_path}", "BIN=" + str(Path(sys.executable).parent)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    (archive,) = tmp_path.glob("opacify-*.zip")
    names = zipfile.ZipFile(archive).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert not [n for n in names if "__pycache__" in n]


def test_register_unregister_twice():
    import bpy

    import blender_addon

    for _ in range(2):
        blender_addon.register()
        assert hasattr(bpy.types.Scene, "opacify")
        assert bpy.ops.opacify.preview_sample.idname() == "OPACIFY_OT_preview_sample"
        assert hasattr(bpy.types, "OPACIFY_PT_main")
        blender_addon.unregister()
        assert not hasattr(bpy.types.Scene, "opacify")
        assert not hasattr(bpy.types, "OPACIFY_PT_main")


def test_properties_and_preview(addon, recipe_file, tmp_path):
    import bpy

    user = bpy.context.scene
    s = user.opacify
    s.recipe, s.output, s.samples, s.seed, s.preview_index = str(recipe_file), str(tmp_path / "out"), 4, 11, 1
    s.override_resolution, s.width, s.height = True, 64, 40
    assert bpy.ops.opacify.preview_sample() == {"FINISHED"}
    preview = bpy.data.scenes["Opacify Preview"]
    meshes = [o for o in preview.objects if o.type == "MESH"]
    assert meshes and preview.camera is not None
    assert (preview.render.resolution_x, preview.render.resolution_y) == (64, 40)
    assert any(o.name == "table" for o in meshes)
    # the preview does not touch the user's scene
    assert user.name != preview.name and not [o for o in user.objects if o.name == "table"]


def test_bad_recipe_is_reported_not_raised(addon, tmp_path):
    import bpy

    bad = tmp_path / "bad.yaml"
    bad.write_text("render: {width: big}\n")
    s = bpy.context.scene.opacify
    s.recipe, s.output = str(bad), str(tmp_path / "out")
    with pytest.raises(RuntimeError, match="render.width"):  # bpy.ops turns report(ERROR) into RuntimeError
        bpy.ops.opacify.preview_sample()
    assert not (tmp_path / "out").exists()


# -- opacify this scene ---------------------------------------------------------------------------


def build_user_blend(path: Path):
    """A glass sphere, an opaque cube on a floor, a camera and a world: saved and re-opened."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 80, 60, 100
    glass = bpy.data.materials.new("my_glass")
    glass.use_nodes = True
    bsdf = glass.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Transmission Weight"].default_value = 1.0
    bsdf.inputs["Roughness"].default_value = 0.05
    paint = bpy.data.materials.new("my_paint")
    paint.use_nodes = True
    paint.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.1, 0.1, 1)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.12, location=(0.0, 0.0, 0.12), segments=48, ring_count=24)
    sphere = bpy.context.object
    sphere.name = "glass_sphere"
    sphere.data.materials.append(glass)
    bpy.ops.mesh.primitive_cube_add(size=0.15, location=(0.25, 0.1, 0.075))
    bpy.context.object.name = "red_cube"
    bpy.context.object.data.materials.append(paint)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    bpy.context.object.name = "floor"
    bpy.context.object.data.materials.append(paint)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location = (0.2, -0.9, 0.55)
    from mathutils import Vector

    cam.rotation_euler = (Vector((0.1, 0, 0.08)) - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.6, 0.7, 0.9, 1)
    scene.world = world
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)


def material_snapshot():
    import bpy

    snap = {}
    for mat in bpy.data.materials:
        values = {}
        for node in mat.node_tree.nodes if mat.node_tree else []:
            for socket in node.inputs:
                if hasattr(socket, "default_value"):
                    v = socket.default_value
                    values[(node.name, socket.identifier)] = tuple(v) if hasattr(v, "__len__") else v
        snap[mat.name] = (mat.pass_index, values)
    slots = {
        o.name: ([s.material.name if s.material else None for s in o.material_slots], o.pass_index)
        for o in bpy.data.objects
    }
    return snap, slots, sorted(s.name for s in bpy.data.scenes)


def test_opacify_this_scene(tmp_path):
    import bpy

    import blender_addon

    build_user_blend(tmp_path / "user.blend")
    blender_addon.register()
    try:
        before = material_snapshot()
        s = bpy.context.scene.opacify
        s.output = str(tmp_path / "ds")
        s.override_render_samples, s.render_samples = True, 4
        assert bpy.ops.opacify.opacify_scene() == {"FINISHED"}
        assert material_snapshot() == before, "the user's materials, slots and scenes must be unchanged"
        assert "opacify_metal_twin" not in bpy.data.materials
        assert bpy.ops.opacify.opacify_scene() == {"FINISHED"}  # a second click appends a sample
    finally:
        blender_addon.unregister()

    root = tmp_path / "ds"
    assert verify(root) == []
    samples = [decode(x) for x in read_samples(root)]
    assert [x["__key__"] for x in samples] == ["s0000000_v000", "s0000001_v000"]
    x = samples[0]
    ids = {o["name"]: o["id"] for o in x["meta"]["objects"]}
    glass = x["mask_obj"] == ids["glass_sphere"]
    assert glass.sum() > 100
    np.testing.assert_array_equal(x["mask_tr"] == 1, glass)  # the masks mark the glass, only the glass
    assert np.abs(x["transparent"].astype(int) - x["opaque"].astype(int))[glass].mean() > 5
    other = (x["mask_obj"] > 0) & ~glass
    assert (
        np.abs(x["transparent"].astype(int) - x["opaque"].astype(int))[other].mean()
        < np.abs(x["transparent"].astype(int) - x["opaque"].astype(int))[glass].mean()
    )
    depth, ray_ids, _, _ = cast(root, x["meta"])  # independent check of depth, K and poses
    same = (ray_ids > 0) & (ray_ids == x["mask_obj"])
    assert same.sum() > 0.97 * (ray_ids > 0).sum()
    assert np.median(np.abs(x["depth"][same] - depth[same]) / depth[same]) < 1e-3


# -- headless batch jobs --------------------------------------------------------------------------

ENTRY = ROOT / "generator" / "blender_entry.py"


def run_entry(*args, python=sys.executable):
    return subprocess.run(
        [python, str(ENTRY), "--", *map(str, args)], capture_output=True, text=True, timeout=600, cwd=ROOT
    )


def test_entry_runs_shards_without_overlap(recipe_file, tmp_path):
    out = tmp_path / "out"
    for shard in (1, 0):  # any order, as array jobs run
        result = run_entry("run", recipe_file, "--out", out, "--shard", shard, "--num-shards", 2)
        assert result.returncode == 0, result.stderr
        mine = sorted(p.name for p in (out / "shards").glob("*.tar"))
        assert all(int(n.split("-")[1][:6]) % 2 in ({1} if shard == 1 else {0, 1}) for n in mine)
    keys = [s["__key__"] for s in read_samples(out)]
    assert sorted(keys) == [f"s{i:07d}_v000" for i in range(4)] and len(set(keys)) == 4
    assert read_manifest(out)["complete"]
    assert verify(out) == []


def test_entry_without_generator_exits_2_with_help(tmp_path):
    base_python = Path(sys.base_prefix) / "bin" / "python3"
    probe = subprocess.run([str(base_python), "-c", "import generator"], capture_output=True, cwd=tmp_path)
    if probe.returncode == 0:
        pytest.skip("the base interpreter can import generator; cannot simulate a bare Blender Python")
    result = subprocess.run(
        [str(base_python), str(ENTRY), "--", "run", "x.yaml", "--out", "y"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 2
    assert "cannot import the `generator` package" in result.stderr and "--python-use-system-env" in result.stderr


def test_entry_prints_its_path():
    result = subprocess.run([sys.executable, "-m", "generator.blender_entry", "--path"], capture_output=True, text=True)
    assert Path(result.stdout.strip()) == ENTRY


def test_background_job_progress_and_cancel(recipe_file, tmp_path):
    import blender_addon.jobs as jobs

    out = tmp_path / "out"
    job = jobs.DatasetJob(jobs.command(recipe_file, out, samples=4, seed=11, resolution=(40, 30)))
    end = time.time() + 300
    while not job.finished and time.time() < end:
        job.poll()
        time.sleep(0.1)
    assert job.process.returncode == 0, job.error()
    assert job.poll() == pytest.approx(1.0)
    assert json.loads(next(iter(read_samples(out)))["meta.json"])["width"] == 40

    out2 = tmp_path / "out2"
    job = jobs.DatasetJob(jobs.command(recipe_file, out2, samples=4, seed=11))
    while job.poll() == 0 and not job.finished:
        time.sleep(0.05)
    job.cancel()
    assert job.process.returncode != 0
    rerun = jobs.DatasetJob(jobs.command(recipe_file, out2, samples=4, seed=11))
    rerun.process.wait(timeout=300)
    assert rerun.process.returncode == 0, rerun.error()
    assert len(list(read_samples(out2))) == 4
