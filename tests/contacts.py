"""Independent contact checks of settled scenes: on the stored meshes and poses, with
trimesh's closest-point queries and signed distances (rtree), not the physics engine and not the
FCL distances the generator snaps with. Used by tests/test_physics.py and bench/bench_physics.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from generator.scene.objects.meshes import load_ply

SETS = ("table", "marker_plate", "container", "room")  # supports and the set: not objects
SAMPLES = 2000  # surface points per object, plus its vertices


def world_meshes(objects, root: Path) -> tuple[list[trimesh.Trimesh], list[str]]:
    """(posed meshes, categories) of scene objects, from the PLY files stored under `root`."""
    meshes, categories = [], []
    for obj in objects:
        vertices, faces, _ = load_ply(root / obj.mesh)
        mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), faces, process=False)
        meshes.append(mesh.apply_transform(np.asarray(obj.object_to_world)))
        categories.append(obj.category)
    return meshes, categories


def measure(meshes: list[trimesh.Trimesh], categories: list[str]) -> list[dict]:
    """Per object (supports left out): `penetration`, the deepest of its surface points inside any
    other mesh (metres, <= 0 when none is inside); `clearance`, the distance to the nearest other
    mesh or support (inf: more than 3 mm); `touches_object`, whether a non-support object is within 1 mm."""
    objects = [i for i, c in enumerate(categories) if c not in SETS]
    points = {i: _surface_points(meshes[i]) for i in objects}
    probe = {  # (i, j): (depth, distance) of i's surface points to mesh j
        (i, j): _probe(meshes[j], points[i])
        for i in objects
        for j in range(len(meshes))
        if j != i and _near(meshes[i], meshes[j])
    }
    out = []
    for i in objects:
        depth, nearest, nearest_object = -np.inf, np.inf, np.inf
        for j in range(len(meshes)):
            if (i, j) not in probe:
                continue
            depth = max(depth, probe[i, j][0])
            gap = min(probe[i, j][1], probe.get((j, i), (0, np.inf))[1])
            nearest = min(nearest, gap)
            if categories[j] not in SETS:
                nearest_object = min(nearest_object, gap)
        out.append({"penetration": depth, "clearance": nearest, "touches_object": bool(nearest_object <= 1e-3)})
    return out


def tilt_deg(object_to_world) -> float:
    """Angle between the object's +Z axis (a vessel's axis) and world up."""
    z = np.asarray(object_to_world)[:3, 2]
    return float(np.degrees(np.arccos(np.clip(z[2] / np.linalg.norm(z), -1, 1))))


def _surface_points(mesh: trimesh.Trimesh) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(mesh, SAMPLES, seed=0)
    return np.concatenate([points, mesh.vertices])


def _near(a: trimesh.Trimesh, b: trimesh.Trimesh, pad: float = 0.01) -> bool:
    return bool(np.all(a.bounds[0] <= b.bounds[1] + pad) and np.all(b.bounds[0] <= a.bounds[1] + pad))


def _close(mesh: trimesh.Trimesh, points: np.ndarray, pad: float) -> np.ndarray:
    return points[np.all((points > mesh.bounds[0] - pad) & (points < mesh.bounds[1] + pad), axis=1)]


def _probe(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[float, float]:
    """(deepest signed distance, positive inside; nearest distance) of the points within 3 mm of
    the closed, outward-facing `mesh`'s bounds ((-inf, inf) when there are none). Inside: behind
    the closest face, confirmed by a containment test (a face normal misleads near edges)."""
    near = _close(mesh, points, pad=0.003)
    deepest, nearest = -np.inf, np.inf
    for chunk in _chunks(near) if len(near) else ():
        closest, distance, face = trimesh.proximity.closest_point(mesh, chunk)
        behind = np.einsum("ij,ij->i", chunk - closest, mesh.face_normals[face]) < 0
        suspect = np.flatnonzero(behind & (distance > 1e-4))
        inside = np.zeros(len(chunk), bool)
        inside[suspect] = mesh.contains(chunk[suspect]) if len(suspect) else False
        deepest = max(deepest, float(np.max(np.where(inside, distance, -distance))))
        nearest = min(nearest, float(distance.min()))
    return deepest, nearest


def _chunks(points: np.ndarray, size: int = 500):
    return np.array_split(points, max(1, int(np.ceil(len(points) / size))))
