"""Pinhole camera maths in the OpenCV convention (x right, y down, z forward; pixel centres at integers).

The Blender camera (-Z forward, +Y up) is converted here and nowhere else.
"""

from __future__ import annotations

import numpy as np

# Right-multiplying an OpenCV camera-to-world matrix by this flips its y and z axes,
# giving Blender's camera-to-world (and back: the matrix is its own inverse).
OPENCV_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])


def sensor_fit_axis(width: int, height: int, sensor_fit: str) -> str:
    """Which image axis the sensor width maps to, as Blender decides it."""
    if sensor_fit == "AUTO":
        return "x" if width >= height else "y"
    if sensor_fit in ("HORIZONTAL", "VERTICAL"):
        return "x" if sensor_fit == "HORIZONTAL" else "y"
    raise ValueError(f"sensor_fit {sensor_fit!r}: allowed AUTO, HORIZONTAL, VERTICAL")


def intrinsics(
    width: int,
    height: int,
    focal_mm: float,
    sensor_width_mm: float,
    sensor_height_mm: float = 24.0,
    sensor_fit: str = "AUTO",
    shift_x: float = 0.0,
    shift_y: float = 0.0,
) -> np.ndarray:
    """K (3x3) of a Blender camera with square pixels, in OpenCV's pixel-centre convention."""
    axis = sensor_fit_axis(width, height, sensor_fit)
    # AUTO fits sensor_width to the larger image side; VERTICAL uses sensor_height.
    sensor = sensor_height_mm if sensor_fit == "VERTICAL" else sensor_width_mm
    fitted_pixels = width if axis == "x" else height
    f = focal_mm / sensor * fitted_pixels
    # Blender shifts the view plane by shift * fitted side; the principal point moves the other way.
    cx = width / 2.0 - shift_x * fitted_pixels - 0.5
    cy = height / 2.0 + shift_y * fitted_pixels - 0.5
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-world (4x4) of a camera at `eye` looking at `target`, world Z up."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up/down: any right vector will do
        x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def to_blender_camera(cam_to_world: np.ndarray) -> np.ndarray:
    """Blender camera-object matrix_world from an OpenCV camera-to-world."""
    return np.asarray(cam_to_world) @ OPENCV_TO_BLENDER


def from_blender_camera(matrix_world: np.ndarray) -> np.ndarray:
    return np.asarray(matrix_world) @ OPENCV_TO_BLENDER


# Mitsuba's camera looks along its +Z with +X to the image left and +Y up.
OPENCV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])


def opencv_to_mitsuba(cam_to_world: np.ndarray) -> np.ndarray:
    """Mitsuba sensor to_world from an OpenCV camera-to-world."""
    return np.asarray(cam_to_world) @ OPENCV_TO_MITSUBA


def project(K: np.ndarray, cam_to_world: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N,3) -> pixel coordinates (N,2) and camera z-depth (N,)."""
    world_to_cam = np.linalg.inv(cam_to_world)
    pc = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    uv = pc @ np.asarray(K).T
    return uv[:, :2] / uv[:, 2:3], pc[:, 2]


def pixel_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int):
    """Per-pixel ray origins and unit world directions through pixel centres (row-major)."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d_cam = pix @ np.linalg.inv(K).T  # z = 1: scaling by ray t gives z-depth directly
    d_world = d_cam @ np.asarray(cam_to_world)[:3, :3].T
    origins = np.broadcast_to(np.asarray(cam_to_world)[:3, 3], d_world.shape)
    return origins, d_world, d_cam
