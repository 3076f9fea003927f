"""The camera model in the OpenCV convention (x right, y down, z forward; pixel centres at integers):
Blender-derived intrinsics, look-at poses, and the projection both ways through the lens and a
flat-port housing (`project`: camera-frame points -> pixels; `pixel_rays`: pixels -> scene rays).

Lens models and coefficient order are OpenCV's (the meta.json `distortion` entry): ``opencv`` is
k1, k2, p1, p2[, k3[, k4, k5, k6]] as in ``cv2.projectPoints``, ``fisheye`` is k1..k4 of OpenCV's
equidistant model. A flat port (underwater) adds Snell's law between lens and scene
(``port_to_water``). Rendering such a camera (the wider pinhole render and the warp) is
generator.scene.view.lens. The Blender camera (-Z forward, +Y up) is converted here and nowhere else.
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


def resized_K(K, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """K of a ``from_size`` (W, H) image -> K of the same camera resized to ``to_size``: per-axis
    linear scaling (fx, cx by the width ratio; fy, cy by the height ratio)."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    return np.diag([sx, sy, 1.0]) @ np.asarray(K, np.float64)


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


# -- lens and flat port: OpenCV's own projection, and its inverse ---------------------------------
def is_distorted(distortion) -> bool:
    """Whether the lens is not an ideal pinhole (a fisheye is not one even with k1..k4 = 0)."""
    if distortion is None or distortion.model == "none":
        return False
    return distortion.model == "fisheye" or any(c != 0 for c in distortion.coeffs)


def _criteria():
    import cv2  # noqa: PLC0415 - cv2 loads only where points or pixels are remapped (this module's importers stay light)

    return (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def port_to_water(xy: np.ndarray, ior: float) -> np.ndarray:
    """Normalized ray coordinates on the air side of a flat port -> in the water (Snell's law at a
    plane perpendicular to the axis: the ray stays in its plane, sin(theta_w) = sin(theta_a) / n)."""
    xy = np.asarray(xy, np.float64)
    r_a = np.hypot(xy[:, 0], xy[:, 1])
    sin_w = r_a / np.sqrt(1 + r_a * r_a) / ior
    r_w = sin_w / np.sqrt(1 - sin_w * sin_w)
    return xy * np.where(r_a > 0, r_w / np.maximum(r_a, 1e-300), 1 / ior)[:, None]


def water_to_port(xy: np.ndarray, ior: float) -> np.ndarray:
    """The inverse of port_to_water; NaN beyond the port's critical angle (no air ray reaches it)."""
    xy = np.asarray(xy, np.float64)
    r_w = np.hypot(xy[:, 0], xy[:, 1])
    sin_a = ior * r_w / np.sqrt(1 + r_w * r_w)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_a = np.where(sin_a < 1, sin_a / np.sqrt(1 - sin_a * sin_a), np.nan)
    return xy * np.where(r_w > 0, r_a / np.maximum(r_w, 1e-300), ior)[:, None]


def project(points_cam: np.ndarray, K, distortion, housing=None) -> np.ndarray:
    """Camera-frame points (N,3), z > 0 -> distorted pixels (N,2) (OpenCV's own projection; behind a
    flat-port `housing`, the point's water ray is first refracted to its air ray)."""
    import cv2  # noqa: PLC0415 - cv2 loads only where points or pixels are remapped (this module's importers stay light)

    pts = np.asarray(points_cam, np.float64).reshape(-1, 3)
    if housing is not None:
        air = water_to_port(pts[:, :2] / pts[:, 2:3], housing.ior)
        pts = np.column_stack([air, np.ones(len(air))])
    pts = pts.reshape(-1, 1, 3)
    K = np.asarray(K, np.float64)
    zero = np.zeros(3)
    if distortion is None or distortion.model == "none":
        uv, _ = cv2.projectPoints(pts, zero, zero, K, None)
    elif distortion.model == "opencv":
        uv, _ = cv2.projectPoints(pts, zero, zero, K, np.asarray(distortion.coeffs, np.float64))
    else:
        uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, K, np.asarray(distortion.coeffs, np.float64))
    return uv.reshape(-1, 2)


def pixel_rays(uv: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """Image pixels (N,2) -> normalized coordinates (N,2) of their rays in the scene (in the water
    behind a housing) and a validity flag."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    K = np.asarray(camera.K, np.float64)
    if is_distorted(camera.distortion):
        xy, ok = undistort_pixels(uv, K, camera.distortion)
    else:
        xy, ok = (uv - K[:2, 2]) / np.diag(K)[:2], np.ones(len(uv), bool)
    if getattr(camera, "housing", None) is not None:
        xy = port_to_water(xy, camera.housing.ior)
    return xy, ok


def undistort_pixels(uv: np.ndarray, K, distortion) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels (N,2) -> normalized pinhole coordinates (N,2) and a validity flag: pixels
    whose ray does not project back onto them (outside the invertible part of the model) are invalid."""
    import cv2  # noqa: PLC0415 - cv2 loads only where points or pixels are remapped (this module's importers stay light)

    pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    K = np.asarray(K, np.float64)
    D = np.asarray(distortion.coeffs, np.float64)
    if distortion.model == "opencv":
        xy = cv2.undistortPointsIter(pts, K, D, None, None, _criteria()).reshape(-1, 2)
    else:
        xy = cv2.fisheye.undistortPoints(pts, K, D, criteria=_criteria()).reshape(-1, 2)
    ok = np.all(np.isfinite(xy), axis=1)
    xy = np.where(ok[:, None], xy, 0.0)
    back = project(np.column_stack([xy, np.ones(len(xy))]), K, distortion)
    ok &= np.linalg.norm(back - uv.reshape(-1, 2), axis=1) < 0.05
    if distortion.model == "fisheye":
        ok &= np.hypot(xy[:, 0], xy[:, 1]) < np.tan(np.radians(85.0))
    return xy, ok
