import numpy as np
import pytest
import trimesh

from generator.scene.objects.meshes import (
    MESH_EXTENSIONS,
    MeshError,
    list_mesh_files,
    load_ply,
    load_user_mesh,
    save_ply,
)
from generator.scene.objects.vessels import make_vessel


@pytest.fixture(scope="module")
def vessel():
    return make_vessel("bottle", np.random.default_rng(1), 0.2, 0.002, {"cap": 1.0, "label": 1.0, "block": 1.0})


def test_ply_round_trip_exact(tmp_path, vessel):
    name = save_ply(vessel.mesh, vessel.face_part, tmp_path)
    v, f, part = load_ply(tmp_path / name)
    assert v.dtype == np.float32 and f.dtype == np.int32 and part.dtype == np.uint8
    assert v.tobytes() == vessel.mesh.vertices.astype(np.float32).tobytes()
    assert np.array_equal(f, vessel.mesh.faces) and np.array_equal(part, vessel.face_part)
    assert part.max() == len(vessel.parts) - 1


def test_ply_name_is_content_hash_and_stable(tmp_path, vessel):
    import hashlib

    name = save_ply(vessel.mesh, vessel.face_part, tmp_path)
    data = (tmp_path / name).read_bytes()
    assert name == hashlib.sha256(data).hexdigest()[:16] + ".ply"
    mtime = (tmp_path / name).stat().st_mtime_ns
    assert save_ply(vessel.mesh, vessel.face_part, tmp_path) == name  # not rewritten
    assert (tmp_path / name).stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temp files left
    other = save_ply(vessel.mesh, np.zeros_like(vessel.face_part), tmp_path)
    assert other != name


def test_ply_readable_by_trimesh(tmp_path, vessel):
    name = save_ply(vessel.mesh, vessel.face_part, tmp_path)
    m = trimesh.load(tmp_path / name, process=False)
    assert np.array_equal(m.vertices, vessel.mesh.vertices.astype(np.float32))
    assert np.array_equal(m.faces, vessel.mesh.faces)


def test_load_foreign_ply(tmp_path):
    box = trimesh.creation.box()
    path = tmp_path / "ascii.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(box, encoding="ascii"))
    v, f, part = load_ply(path)
    assert np.allclose(v, box.vertices) and np.array_equal(f, box.faces)
    assert part.dtype == np.uint8 and not part.any() and len(part) == len(f)


def test_ply_loads_in_mitsuba(tmp_path, vessel):
    import mitsuba as mi  # a dependency; scalar_rgb is in every build

    mi.set_variant("scalar_rgb")
    name = save_ply(vessel.mesh, vessel.face_part, tmp_path)
    shape = mi.load_dict({"type": "ply", "filename": str(tmp_path / name)})
    assert shape.face_count() == len(vessel.mesh.faces)
    assert shape.vertex_count() == len(vessel.mesh.vertices)


def test_load_ply_errors(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"this is not a ply")
    with pytest.raises(MeshError, match="bad.ply"):
        load_ply(bad)
    with pytest.raises(MeshError, match="missing.ply"):
        load_ply(tmp_path / "missing.ply")


def messy_box():
    """A 3 x 0.5 x 1 box offset in space, with unmerged vertices, a duplicate and a null face."""
    box = trimesh.creation.box(extents=(3.0, 0.5, 1.0))
    box.apply_translation((10, -4, 7))
    v = box.vertices[box.faces].reshape(-1, 3)  # every face has its own vertices
    f = np.arange(len(v)).reshape(-1, 3)
    f = np.vstack([f, f[:1], [[0, 0, 1]]])  # duplicate face + zero-area face
    return trimesh.Trimesh(v, f, process=False)


@pytest.mark.parametrize("ext", [".obj", ".stl", ".ply", ".glb"])
def test_user_mesh_cleaned_scaled_placed(tmp_path, ext):
    path = tmp_path / f"messy{ext}"
    messy_box().export(path)
    m = load_user_mesh(path, 0.12)
    assert len(m.faces) == 12 and len(m.vertices) == 8
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.extents.max() == pytest.approx(0.12)
    assert np.allclose(m.extents, np.array([3.0, 0.5, 1.0]) * 0.04)
    assert m.vertices[:, 2].min() == 0.0
    lo, hi = m.bounds
    assert np.allclose((lo + hi)[:2], 0.0, atol=1e-9)


def test_user_mesh_inside_out_is_flipped(tmp_path):
    box = trimesh.creation.box()
    box.invert()
    path = tmp_path / "inv.obj"
    box.export(path)
    assert load_user_mesh(path, 1.0).volume > 0


def test_user_mesh_scene_flattened(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), transform=trimesh.transformations.translation_matrix((2, 0, 0)))
    scene.add_geometry(trimesh.creation.icosphere())
    path = tmp_path / "scene.glb"
    scene.export(path)
    m = load_user_mesh(path, 0.5)
    assert m.extents.max() == pytest.approx(0.5) and m.vertices[:, 2].min() == 0.0
    assert m.extents[0] > m.extents[1]  # both parts kept: box offset along x


def test_user_mesh_errors(tmp_path):
    garbage = tmp_path / "garbage.obj"
    garbage.write_bytes(b"\x00\xff\x13 definitely not a mesh \x00" * 10)
    with pytest.raises(MeshError, match="garbage.obj"):
        load_user_mesh(garbage, 0.1)
    junk_glb = tmp_path / "junk.glb"
    junk_glb.write_bytes(b"glTF nonsense")
    with pytest.raises(MeshError, match="junk.glb"):
        load_user_mesh(junk_glb, 0.1)
    flat = tmp_path / "degenerate.ply"
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False).export(flat)
    with pytest.raises(MeshError, match="degenerate.ply"):
        load_user_mesh(flat, 0.1)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="nan.obj"):
        load_user_mesh(nan, 0.1)
    with pytest.raises(MeshError, match="nope.stl"):
        load_user_mesh(tmp_path / "nope.stl", 0.1)


def test_list_mesh_files(tmp_path):
    (tmp_path / "sub").mkdir()
    for rel in ["b.obj", "sub/a.PLY", "sub/c.glb", "notes.txt", "z.stl"]:
        (tmp_path / rel).write_bytes(b"x")
    files = list_mesh_files(tmp_path)
    assert files == sorted(files)
    assert [p.name for p in files] == ["b.obj", "a.PLY", "c.glb", "z.stl"]
    assert all(p.suffix.lower() in MESH_EXTENSIONS for p in files)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MeshError, match="empty"):
        list_mesh_files(empty)
    with pytest.raises(MeshError, match="missing"):
        list_mesh_files(tmp_path / "missing")
