"""Physically plausible placement: rest poses on the table plane and non-overlapping footprints.

Objects rest on z = 0 (the table top). Each posed object is enclosed in a vertical cylinder
(its footprint circle); disjoint circles guarantee the objects never interpenetrate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

CONTACT_GAP = 1e-4  # lift above the table so contact faces are not coplanar (no z-fighting)


@dataclass
class Posed:
    rotation: np.ndarray  # 3x3, applied about the object-frame origin
    offset: np.ndarray  # translation that puts min z at CONTACT_GAP and the footprint centre at the origin
    radius: float  # footprint circle radius
    height: float


def yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def lying() -> np.ndarray:
    """Tip the object's +Z axis over onto the table (+Z -> +Y)."""
    return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def pose_footprint(vertices: np.ndarray, rotation: np.ndarray) -> Posed:
    v = vertices @ rotation.T
    lo, hi = v.min(0), v.max(0)
    centre = (lo[:2] + hi[:2]) / 2
    radius = float(np.linalg.norm(v[:, :2] - centre, axis=1).max())
    offset = np.array([-centre[0], -centre[1], CONTACT_GAP - lo[2]])
    return Posed(rotation, offset, radius, float(hi[2] - lo[2]))


MAX_HULL_FACES = 2000  # stable poses cost ~0.2 ms per convex-hull face: a finer hull rests alike, slower
MAX_HULL_POINTS = 20000  # vertices the hull is computed from
POSE_THRESHOLD = 0.02  # stable poses less likely than this are left out


@lru_cache(maxsize=64)
def _stable_poses(key: int, vertices_bytes: bytes, faces_bytes: bytes):
    """(rotations (n,3,3), probabilities) of the mesh's rest poses; n = 0 when none is likely
    (a sphere rests on any point)."""
    mesh = trimesh.Trimesh(
        np.frombuffer(vertices_bytes, np.float64).reshape(-1, 3),
        np.frombuffer(faces_bytes, np.int64).reshape(-1, 3),
        process=False,
    )
    none = np.zeros((0, 3, 3)), np.zeros(0)
    with np.errstate(invalid="ignore", divide="ignore"):  # zero-volume meshes: NaN centre of mass
        hull = _coarse_hull(mesh.vertices)
        com = mesh.center_mass
        if not _inside(com, hull):  # trimesh would retry a centre of mass outside the hull forever
            com = hull.center_mass
        if not _inside(com, hull):  # flat: nothing to rest on
            return none
        transforms, probs = trimesh.poses.compute_stable_poses(
            hull, center_mass=com, n_samples=1, threshold=POSE_THRESHOLD
        )
    if len(probs) == 0:
        return none
    return transforms[:, :3, :3], probs / probs.sum()


def _coarse_hull(vertices: np.ndarray) -> trimesh.Trimesh:
    """The convex hull, from evenly thinned hull vertices when it would have more than
    MAX_HULL_FACES faces (the same rest poses, in bounded time)."""
    # QJ (joggled input): qhull without it can run for minutes on many co-circular points (a
    # finely tessellated glass rim); thinning bounds the time on huge meshes
    points = vertices[:: max(1, len(vertices) // MAX_HULL_POINTS)]
    points = points[ConvexHull(points, qhull_options="QJ").vertices]
    if len(points) > MAX_HULL_FACES // 2:  # a hull of V points has about 2V faces
        points = points[:: int(np.ceil(len(points) / (MAX_HULL_FACES // 2)))]
    return trimesh.convex.convex_hull(points, qhull_options="QJ")


def _inside(point: np.ndarray, hull: trimesh.Trimesh) -> bool:
    return bool(np.all(np.einsum("ij,ij->i", point - hull.triangles_center, hull.face_normals) < 0))


def stable_rotation(mesh: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    """A rest orientation of an arbitrary mesh, drawn by its stable-pose probability; a mesh with
    no likely rest pose (a sphere) keeps the orientation of its file."""
    v = np.ascontiguousarray(mesh.vertices, np.float64)
    f = np.ascontiguousarray(mesh.faces, np.int64)
    rotations, probs = _stable_poses(hash(v.tobytes()), v.tobytes(), f.tobytes())
    if len(probs) == 0:
        return np.eye(3)
    return rotations[rng.choice(len(probs), p=probs)]


def place_footprints(
    radii: list[float], rng: np.random.Generator, table_half: float, margin: float = 0.005, attempts: int = 200
) -> list[np.ndarray | None]:
    """Rejection-sample disjoint circle centres in a disc sized to the objects, each circle wholly
    on the square table top of half-side `table_half` (None = no room)."""
    region = max(0.12, 1.6 * float(np.sqrt(np.sum(np.square(radii)))))
    placed: list[tuple[np.ndarray, float]] = []
    out: list[np.ndarray | None] = []
    for r in radii:
        spot, reach = None, min(region, table_half - r - margin)
        for _ in range(attempts if reach > 0 else 0):
            rho, ang = reach * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            p = np.array([rho * np.cos(ang), rho * np.sin(ang)])
            if all(np.linalg.norm(p - q) >= r + rq + margin for q, rq in placed):
                spot = p
                break
        if spot is not None:
            placed.append((spot, r))
        out.append(spot)
    return out


def object_to_world(posed: Posed, xy: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = posed.rotation
    m[:3, 3] = posed.offset + np.array([xy[0], xy[1], 0.0])
    return m
