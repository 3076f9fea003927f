"""Lens distortion: render an undistorted pinhole image at a margin, then warp it to the distorted one.

Models and coefficient order are OpenCV's (the meta.json `distortion` entry):

- ``opencv``: k1, k2, p1, p2[, k3[, k4, k5, k6]] as in ``cv2.projectPoints``;
- ``fisheye``: k1, k2, k3, k4 of OpenCV's equidistant model (``cv2.fisheye.projectPoints``).

K in meta.json stays the pinhole matrix of the model: a camera-frame point X lands on the pixel
``cv2.projectPoints(X, 0, 0, K, coeffs)`` (or the fisheye variant). The renderer renders with a
wider pinhole ``K_render`` whose image covers every distorted pixel's ray, and each distorted
pixel (u, v) reads the render at K_render · undistort(u, v): bilinear for RGB, nearest for ids,
depth (z-depth is unchanged by the warp: the ray is the same) and normals. Pure numpy + OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_RENDER_SCALE = 2.5  # the undistorted render is at most this many times the image side
PAD = 2  # render pixels beyond the outermost ray on each side (bilinear needs a neighbour)
_CRITERIA = None


def coeff_counts(model: str) -> tuple[int, ...]:
    return {"none": (0,), "opencv": (4, 5, 8), "fisheye": (4,)}[model]


def is_distorted(distortion) -> bool:
    return distortion is not None and distortion.model != "none" and any(c != 0 for c in distortion.coeffs)


def _criteria():
    import cv2

    return (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def project(points_cam: np.ndarray, K, distortion) -> np.ndarray:
    """Camera-frame points (N,3), z > 0 -> distorted pixels (N,2) (OpenCV's own projection)."""
    import cv2

    pts = np.asarray(points_cam, np.float64).reshape(-1, 1, 3)
    K = np.asarray(K, np.float64)
    zero = np.zeros(3)
    if distortion is None or distortion.model == "none":
        uv, _ = cv2.projectPoints(pts, zero, zero, K, None)
    elif distortion.model == "opencv":
        uv, _ = cv2.projectPoints(pts, zero, zero, K, np.asarray(distortion.coeffs, np.float64))
    else:
        uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, K, np.asarray(distortion.coeffs, np.float64))
    return uv.reshape(-1, 2)


def undistort_pixels(uv: np.ndarray, K, distortion) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels (N,2) -> normalized pinhole coordinates (N,2) and a validity flag: pixels
    whose ray does not project back onto them (outside the invertible part of the model) are invalid."""
    import cv2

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


@dataclass
class RenderCamera:
    """The wider pinhole camera rendered before the warp, and the warp itself."""

    width: int
    height: int
    focal_mm: float
    sensor_width_mm: float
    shift_x: float
    shift_y: float
    K: np.ndarray  # K_render (OpenCV pixel-centre convention)
    map_x: np.ndarray  # (H, W) float32: render x of each distorted pixel (-1e4 = no ray)
    map_y: np.ndarray


def render_camera(camera, max_scale: float = MAX_RENDER_SCALE) -> RenderCamera:
    """K_render and the remap tables for a distorted `camera` (scene.Camera)."""
    from .camera import intrinsics

    w, h, K = camera.width, camera.height, np.asarray(camera.K, np.float64)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy, ok = undistort_pixels(np.column_stack([u.ravel(), v.ravel()]), K, camera.distortion)
    if not ok.any():
        raise ValueError("distortion model maps no pixel to a valid ray")
    lo, hi = xy[ok].min(0), xy[ok].max(0)
    f = float(max(K[0, 0], K[1, 1]))
    span = np.maximum(hi - lo, 1e-6)
    # same pixel pitch as the distorted image's centre, unless that makes the render too large
    f_r = min(f, max_scale * w / span[0], max_scale * h / span[1])
    width = int(np.ceil(f_r * span[0])) + 1 + 2 * PAD
    height = int(np.ceil(f_r * span[1])) + 1 + 2 * PAD
    cx, cy = PAD - f_r * lo[0], PAD - f_r * lo[1]
    fitted = max(width, height)  # Blender sensor fit AUTO: the sensor width spans the larger side
    sensor = float(camera.sensor_width_mm)
    focal_mm = f_r * sensor / fitted
    shift_x = (width / 2.0 - 0.5 - cx) / fitted
    shift_y = (cy - height / 2.0 + 0.5) / fitted
    K_r = intrinsics(width, height, focal_mm, sensor, camera.sensor_height_mm, "AUTO", shift_x, shift_y)
    assert np.allclose(K_r, [[f_r, 0, cx], [0, f_r, cy], [0, 0, 1]], atol=1e-6), K_r
    map_x = np.where(ok, f_r * xy[:, 0] + cx, -1e4).reshape(h, w).astype(np.float32)
    map_y = np.where(ok, f_r * xy[:, 1] + cy, -1e4).reshape(h, w).astype(np.float32)
    return RenderCamera(width, height, focal_mm, sensor, shift_x, shift_y, K_r, map_x, map_y)


def warp(image: np.ndarray, rc: RenderCamera, nearest: bool) -> np.ndarray:
    """An undistorted render (Hr, Wr[, C]) -> the distorted image (H, W[, C]); 0 where no ray."""
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    a = np.ascontiguousarray(image, np.float32)
    kw = dict(interpolation=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if a.ndim == 2 or a.shape[2] <= 4:
        out = cv2.remap(a, rc.map_x, rc.map_y, **kw)
        return out.reshape(rc.map_x.shape + a.shape[2:])
    return np.stack([cv2.remap(np.ascontiguousarray(a[..., i]), rc.map_x, rc.map_y, **kw)
                     for i in range(a.shape[2])], axis=-1)


def warp_passes(passes: dict[str, np.ndarray], rc: RenderCamera, index: str = "IndexOB.V") -> dict[str, np.ndarray]:
    """Every pass of one render: colour bilinear; ids nearest; depth and normals bilinear where the
    four render pixels around the ray belong to one object (inside a surface: sub-pixel exact on
    slanted planes), nearest elsewhere (silhouettes never mix two surfaces)."""
    out = {name: warp(a, rc, nearest=not name.startswith("Image")) for name, a in passes.items()}
    if index not in passes:
        return out
    ids = np.asarray(passes[index], np.float32)
    mean, mean_sq = warp(ids, rc, nearest=False), warp(ids * ids, rc, nearest=False)
    one_object = (np.abs(mean - out[index]) < 1e-3) & (np.abs(mean_sq - mean * mean) < 1e-3) & (out[index] > 0.5)
    for name, a in passes.items():
        if name.startswith(("Depth", "Normal")):
            smooth = warp(a, rc, nearest=False)
            out[name] = np.where(one_object, smooth, out[name])
    return out


def meta_entry(distortion) -> dict:
    if distortion is None:
        return {"model": "none", "coeffs": []}
    return {"model": distortion.model, "coeffs": [float(c) for c in distortion.coeffs]}
