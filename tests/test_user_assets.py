"""User mesh folders and HDR folders flow through sampling (no Blender needed)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from generator.image_codecs import write_exr
from generator.recipe import recipe_from_dict
from generator.scene.assets import DatasetStore
from generator.scene.objects.meshes import load_ply
from generator.scene.sampling import describe, sample_scene
from generator.scene.set import environments


def user_recipe(tmp_path, extra=None):
    meshes = tmp_path / "meshes_in"
    meshes.mkdir()
    trimesh.creation.box(extents=[0.02, 0.05, 0.09]).export(meshes / "brick.stl")
    trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.03).export(meshes / "ring.obj")
    (meshes / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    hdrs = tmp_path / "hdrs"
    hdrs.mkdir()
    write_exr(hdrs / "sky.exr", {"RGB": np.full((8, 16, 3), 0.5, np.float32)})
    data = {
        "seed": 5,
        "transparent": {
            "count": [3, 4],
            "mesh_folders": [str(meshes)],
            "user_mesh_probability": 1.0,
            "height": [0.05, 0.1],
        },
        "distractors": {"count": 0},
        "environment": {"blender_weight": 0, "procedural_weight": 0, "folders": [str(hdrs)]},
        **(extra or {}),
    }
    return recipe_from_dict(data), hdrs / "sky.exr"


def test_user_meshes_are_scaled_posed_and_broken_ones_reported(tmp_path):
    recipe, sky = user_recipe(tmp_path)
    store = DatasetStore(tmp_path / "out")
    users, dropped = 0, []
    for scene in range(8):
        build = sample_scene(recipe, scene, store)
        dropped += build.dropped
        env = build.environment  # the dataset's own copy of the user HDRI (portable)
        assert env.source == "folder" and env.name == sky.name and env.path.startswith("environments/")
        assert (tmp_path / "out" / env.path).read_bytes() == sky.read_bytes()
        for obj in build.objects[:-1]:
            assert obj.category == "user" and obj.source["path"].endswith((".stl", ".obj"))
            v, f, _ = load_ply(tmp_path / "out" / obj.mesh)
            extent = np.ptp(v, axis=0).max()
            assert abs(extent - obj.source["size"]) < 1e-5  # scaled to the drawn size
            m = np.array(obj.object_to_world)
            world = v @ m[:3, :3].T + m[:3, 3]
            assert 0 <= world[:, 2].min() < 1e-3  # resting on the table
            users += 1
    assert users > 0
    assert any("broken.ply" in d for d in dropped), dropped  # reported with its path


def test_stable_pose_of_a_brick_lies_on_a_face(tmp_path):
    recipe, _ = user_recipe(tmp_path)
    bricks = 0
    for scene in range(6):
        for obj in sample_scene(recipe, scene, DatasetStore(tmp_path / "out")).objects[:-1]:
            if obj.source["path"].endswith("brick.stl"):
                rot = np.array(obj.object_to_world)[:3, :3]
                assert np.isclose(np.abs(rot[2]).max(), 1.0, atol=1e-6)  # a box at rest: one axis vertical
                bricks += 1
    assert bricks > 0


def test_description_is_deterministic_with_user_assets(tmp_path):
    recipe, _ = user_recipe(tmp_path)
    a = describe(recipe, sample_scene(recipe, 2, DatasetStore(tmp_path / "a")), 0)
    b = describe(recipe, sample_scene(recipe, 2, DatasetStore(tmp_path / "b")), 0)
    assert a.model_dump_json() == b.model_dump_json()


def test_folder_hdris_listing(tmp_path):
    _, sky = user_recipe(tmp_path)
    assert environments.folder_hdris([sky.parent]) == (sky,)


@pytest.mark.slow
def test_bpy_loads_after_user_mesh_cleaning(tmp_path):
    """pymeshlab and bpy ship different libembree4 builds; cleaning a mesh first must not break bpy."""
    import subprocess
    import sys

    trimesh.creation.box().export(tmp_path / "box.stl")
    code = (
        "from pathlib import Path; from generator.scene.objects.meshes import load_user_mesh; "
        f"load_user_mesh(Path({str(tmp_path / 'box.stl')!r}), 0.1); import bpy; print(bpy.app.version_string)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
