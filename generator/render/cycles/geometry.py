"""Blender data from the scene description's plain arrays: 4x4 matrices (object and camera poses, also
the stereo IR cameras') and meshes that keep the stored vertices and triangles exactly."""

from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix


def blender_matrix(rows):
    """A mathutils Matrix of a 4x4 pose (nested lists or an array)."""
    return Matrix([list(map(float, r)) for r in np.asarray(rows)])


def mesh_from_arrays(name: str, vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray):
    """A Blender mesh with exactly the stored vertices and triangles (no re-triangulation)."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("material_index", face_part.astype(np.int32))
    mesh.update(calc_edges=True)
    mesh.shade_smooth()
    mesh.set_sharp_from_angle(angle=math.radians(35.0))  # smooth walls, crisp rims and box edges
    return mesh
