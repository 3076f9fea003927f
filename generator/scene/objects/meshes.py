"""Mesh files: content-addressed binary PLY I/O (shared by Blender and Mitsuba) and user meshes.

Our PLY layout is fixed so Blender and Mitsuba read byte-identical geometry:
float32 x, y, z per vertex; per face a uchar-counted int32 index list plus a uchar "part".
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
import tempfile
from pathlib import Path

import numpy as np
import trimesh

MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".gltf")
# user meshes above these are refused (left out of the scene, reason in meta), not cleaned for
# minutes: docs/assets.md; decimate such a mesh first
MAX_USER_MESH_FACES = 200_000
MAX_USER_MESH_BYTES = 256 << 20

_VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
_FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("part", "u1")])  # packed, no padding
_HEADER = (
    "ply\nformat binary_little_endian 1.0\n"
    "element vertex {nv}\nproperty float x\nproperty float y\nproperty float z\n"
    "element face {nf}\nproperty list uchar int vertex_indices\nproperty uchar part\n"
    "end_header\n"
)


def _import_pymeshlab():
    """Import pymeshlab so that bpy still loads afterwards in the same process.

    pymeshlab and bpy both ship a libembree4.so.4; whichever loads first wins the soname, and
    bpy needs its newer build (else: "undefined symbol: rtcGetSceneTraversable"). Loading bpy's
    copy first (the library only, not bpy) serves both.
    """
    spec = importlib.util.find_spec("bpy")
    for root in (spec.submodule_search_locations or []) if spec else []:
        embree = Path(root) / "lib" / "libembree4.so.4"
        if embree.exists():
            ctypes.CDLL(str(embree))
            break
    import pymeshlab  # noqa: PLC0415 - pymeshlab must load after bpy's libembree4 (above)

    return pymeshlab


class MeshError(Exception):
    """A mesh file could not be read or used; the message names the path and the reason."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = Path(path), reason


# ---------------------------------------------------------------------------------------------
# PLY


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray) -> bytes:
    """Serialize to our binary PLY layout (deterministic: same arrays -> same bytes)."""
    vertices, faces = np.asarray(vertices), np.asarray(faces)
    face_part = np.asarray(face_part)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(face_part) != len(faces):
        raise ValueError("faces must be (M, 3) triangles with one part value per face")
    v = np.empty(len(vertices), _VERTEX_DTYPE)
    v["x"], v["y"], v["z"] = np.asarray(vertices, np.float32).T
    f = np.empty(len(faces), _FACE_DTYPE)
    f["n"], f["v"], f["part"] = 3, faces.astype("<i4"), face_part.astype(np.uint8)
    head = _HEADER.format(nv=len(v), nf=len(f)).encode("ascii")
    return head + v.tobytes() + f.tobytes()


def save_ply(mesh: trimesh.Trimesh, face_part: np.ndarray, folder: Path) -> str:
    """Write `mesh` as "<sha256[:16]>.ply" in `folder` (atomically, once); return the file name."""
    data = ply_bytes(mesh.vertices, mesh.faces, face_part)
    name = hashlib.sha256(data).hexdigest()[:16] + ".ply"
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / name).exists():  # content-addressed: same name means same bytes
        return name
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; datasets are shared read-only
        os.replace(tmp, folder / name)  # readers never see a half-written file
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return name


def _read_header(path: Path, raw: bytes) -> tuple[list[str], int]:
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise MeshError(path, "not a PLY file (no 'ply' magic / end_header)")
    nl = raw.find(b"\n", end)
    return raw[:end].decode("ascii", "replace").splitlines(), nl + 1


SMOOTH_ANGLE_DEG = 35.0  # the Cycles adapter's auto-smooth angle: smooth walls, sharp rims and box edges


def part_ply(path: Path, part: int, folder: Path) -> Path | None:
    """A PLY of one part's faces of a stored mesh, with vertex normals smoothed like the Cycles
    adapter's (split at edges sharper than SMOOTH_ANGLE_DEG); vertex positions keep their float32
    values. Content-named in `folder`; None if the part has no faces. Renderers that take one
    material per shape (Mitsuba) load these."""
    vertices, faces, face_part = load_ply(path)
    if not np.any(face_part == part):
        return None
    mesh = trimesh.Trimesh(vertices.astype(np.float64), faces, process=False)
    shaded = trimesh.graph.smooth_shade(mesh, angle=np.radians(SMOOTH_ANGLE_DEG), facet_minarea=None)
    sub = shaded.faces[face_part == part]
    used, inverse = np.unique(sub, return_inverse=True)
    vert = np.empty(len(used), np.dtype([(c, "<f4") for c in ("x", "y", "z", "nx", "ny", "nz")]))
    for i, c in enumerate("xyz"):
        vert[c] = shaded.vertices[used, i]
        vert["n" + c] = shaded.vertex_normals[used, i]
    face = np.empty(len(sub), np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
    face["n"], face["v"] = 3, inverse.reshape(-1, 3)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vert)}\n"
        + "".join(f"property float {c}\n" for c in vert.dtype.names)
        + f"element face {len(face)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    data = header.encode() + vert.tobytes() + face.tobytes()
    out = Path(folder) / (hashlib.sha256(data).hexdigest()[:16] + ".ply")
    if not out.exists():
        Path(folder).mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, out)
    return out


def load_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a PLY -> (vertices float32 (N,3), faces int32 (M,3), face_part uint8 (M,)).

    Files in our own layout are read exactly with numpy; anything else goes through trimesh.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise MeshError(path, f"cannot read file ({exc.strerror})") from exc
    lines, start = _read_header(path, raw)
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in lines if ln.startswith("element ")}
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    ours = _HEADER.format(nv=nv, nf=nf).encode("ascii")
    if raw.startswith(ours):
        need = len(ours) + nv * _VERTEX_DTYPE.itemsize + nf * _FACE_DTYPE.itemsize
        if len(raw) < need:
            raise MeshError(path, f"truncated PLY ({len(raw)} bytes, header needs {need})")
        v = np.frombuffer(raw, _VERTEX_DTYPE, nv, len(ours))
        f = np.frombuffer(raw, _FACE_DTYPE, nf, len(ours) + nv * _VERTEX_DTYPE.itemsize)
        if nf and np.any(f["n"] != 3):
            raise MeshError(path, "non-triangle face in PLY")
        verts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float32)
        return verts, f["v"].astype(np.int32), f["part"].astype(np.uint8)
    return _load_ply_generic(path)


def _load_ply_generic(path: Path):
    try:
        mesh = trimesh.load(path, file_type="ply", process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad input
        raise MeshError(path, f"unreadable PLY ({exc})") from exc
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int32).reshape(-1, 3)
    part = np.zeros(len(faces), np.uint8)
    raw_face = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data", {})
    if "part" in raw_face and len(raw_face["part"]) == len(faces):
        part = np.asarray(raw_face["part"]).reshape(-1).astype(np.uint8)
    return np.asarray(mesh.vertices, np.float32), faces, part


# ---------------------------------------------------------------------------------------------
# user meshes


def list_mesh_files(folder: Path) -> list[Path]:
    """All mesh files under `folder` (recursive, sorted); MeshError if missing or empty."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MeshError(folder, "mesh folder does not exist")
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_EXTENSIONS)
    if not files:
        raise MeshError(folder, f"no mesh files ({', '.join(MESH_EXTENSIONS)}) in folder")
    return files


def read_mesh_file(path: Path) -> trimesh.Trimesh:
    """A user mesh file as stored (its units, its own topology; no cleaning): MeshError naming the
    path when it is missing, too large, unreadable, empty or not finite."""
    if not path.is_file():
        raise MeshError(path, "file does not exist")
    if path.stat().st_size > MAX_USER_MESH_BYTES:
        raise MeshError(path, f"file of {path.stat().st_size} bytes, more than the limit of {MAX_USER_MESH_BYTES}")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)  # scenes are flattened
    except Exception as exc:
        raise MeshError(path, f"unreadable mesh file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(path, "mesh has no faces")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError(path, "mesh has non-finite vertex coordinates")
    return loaded


def _clean(path: Path, mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """pymeshlab clean-up: merge/dedupe, drop null faces, orient coherently."""
    pymeshlab = _import_pymeshlab()
    try:
        return _clean_with(pymeshlab, path, mesh)
    except pymeshlab.PyMeshLabException as exc:  # e.g. non-manifold faces cannot be oriented
        details = " ".join(str(exc).split())
        raise MeshError(path, f"mesh cleaning failed ({details}); repair the mesh") from None


def _clean_with(pymeshlab, path: Path, mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.asarray(mesh.vertices, np.float64), face_matrix=np.asarray(mesh.faces, np.int32)
        )
    )
    diag = float(np.linalg.norm(mesh.extents)) or 1.0
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(diag * 1e-6))  # float noise only
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    if m.face_number() == 0:
        raise MeshError(path, "mesh is empty after cleaning (only degenerate faces)")
    ms.meshing_re_orient_faces_coherently()
    m = ms.current_mesh()
    return m.vertex_matrix().copy(), m.face_matrix().astype(np.int64)


def load_user_mesh(path: Path, size: float) -> trimesh.Trimesh:
    """Load, clean, scale (largest bbox extent == size) and place (bbox centred in x, y; min z 0)."""
    path = Path(path)
    loaded = read_mesh_file(path)
    if len(loaded.faces) > MAX_USER_MESH_FACES:  # before cleaning, the slow part
        raise MeshError(
            path, f"{len(loaded.faces)} faces, more than the limit of {MAX_USER_MESH_FACES} (decimate the mesh first)"
        )
    v, f = _clean(path, loaded)
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    if mesh.is_watertight and mesh.volume < 0:  # closed but inside-out: flip to outward
        mesh.invert()
    extent = float(mesh.extents.max())
    if not np.isfinite(extent) or extent <= 0:
        raise MeshError(path, "mesh has zero size")
    verts = mesh.vertices * (float(size) / extent)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    verts[:, :2] -= 0.5 * (lo[:2] + hi[:2])
    verts[:, 2] -= lo[2]
    return trimesh.Trimesh(vertices=verts, faces=mesh.faces, process=False)
