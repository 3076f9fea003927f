"""Rendering a distorted lens: render an undistorted pinhole image at a margin, then warp it to the
distorted one; and the meta.json lens entries (the in-water calibration of a flat port).

The lens models and the projection both ways are generator.scene.view.camera's (`project`, `pixel_rays`).
K in meta.json stays the pinhole matrix of the model: a camera-frame point X lands on the pixel
``cv2.projectPoints(X, 0, 0, K, coeffs)`` (or the fisheye variant). The renderer renders with a
wider pinhole ``K_render`` whose image covers every distorted pixel's ray, and each distorted
pixel (u, v) reads the render at K_render · undistort(u, v): bilinear for RGB, nearest for ids,
depth (z-depth is unchanged by the warp: the ray is the same) and normals. Pure numpy + OpenCV.

A flat-port ``housing`` (underwater) adds Snell's law between lens and scene: the lens maps pixels
to air rays as above, the port bends each into its water ray (``port_to_water``), and the render is
a pinhole in the water at the same centre of projection. A thin port at the centre of projection
makes this exact (its glass only shifts rays by a fraction of its thickness, which is neglected).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.scene.description import Distortion
from generator.scene.view.camera import intrinsics, is_distorted, pixel_rays, project

MAX_RENDER_SCALE = 2.5  # the undistorted render is at most this many times the image side
PAD = 2  # render pixels beyond the outermost ray on each side (bilinear needs a neighbour)


def needs_warp(camera) -> bool:
    """Whether a camera's image differs from its pinhole render (lens distortion or a port)."""
    return is_distorted(camera.distortion) or getattr(camera, "housing", None) is not None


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
    """K_render and the remap tables for a distorted (or port-housed) `camera` (scene.Camera)."""
    w, h, K = camera.width, camera.height, np.asarray(camera.K, np.float64)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy, ok = pixel_rays(np.column_stack([u.ravel(), v.ravel()]), camera)
    if not ok.any():
        raise ValueError("distortion model maps no pixel to a valid ray")
    lo, hi = xy[ok].min(0), xy[ok].max(0)
    f = float(max(K[0, 0], K[1, 1]))
    if getattr(camera, "housing", None) is not None:  # the port magnifies by ~n: keep the pitch
        f *= camera.housing.ior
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


def warp(image: np.ndarray, rc: RenderCamera, nearest: bool = False, cubic: bool = False) -> np.ndarray:
    """An undistorted render (Hr, Wr[, C]) -> the distorted image (H, W[, C]); 0 where no ray.
    Bilinear by default; `nearest` for ids; `cubic` for colour (sharper, clamped at 0)."""
    import cv2  # noqa: PLC0415 - cv2 loads only where points or pixels are remapped (this module's importers stay light)

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
    a = np.ascontiguousarray(image, np.float32)
    kw = dict(interpolation=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if a.ndim == 2 or a.shape[2] <= 4:
        out = cv2.remap(a, rc.map_x, rc.map_y, **kw).reshape(rc.map_x.shape + a.shape[2:])
    else:
        out = np.stack(
            [cv2.remap(np.ascontiguousarray(a[..., i]), rc.map_x, rc.map_y, **kw) for i in range(a.shape[2])], axis=-1
        )
    return np.maximum(out, 0.0) if cubic else out


def warp_passes(passes: dict[str, np.ndarray], rc: RenderCamera, index: str = "IndexOB.V") -> dict[str, np.ndarray]:
    """Every pass of one render: colour bicubic (bilinear resampling blurs a pixel more: marker
    corners, seen through the sRGB curve, drift 0.5-0.6 px towards the black); ids
    nearest; depth and normals bilinear where the four render pixels around the ray belong to one
    object (inside a surface: sub-pixel exact on slanted planes), nearest elsewhere (silhouettes
    never mix two surfaces)."""
    colour = {name for name in passes if name.startswith("Image")}
    out = {name: warp(a, rc, nearest=name not in colour, cubic=name in colour) for name, a in passes.items()}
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


def camera_meta(camera) -> dict:
    """The meta.json lens entries of a camera: `distortion` (always); behind a flat port also the
    `housing` and its `water_calibration`."""
    d = camera.distortion
    entry = {
        "distortion": {"model": "none", "coeffs": []}
        if d is None
        else {"model": d.model, "coeffs": [float(c) for c in d.coeffs]}
    }
    if camera.housing is not None:
        entry["housing"] = camera.housing.model_dump()
        entry["water_calibration"] = water_calibration(camera)
    return entry


def water_calibration(camera, grid: int = 64) -> dict:
    """What an in-water calibration of a port-housed camera gives (§2.1 of Klein et al., "Monocular
    Underwater Vision Pipeline for 6DoF Annotations": "the parameterized distortion model calibrated
    for the right medium"): the pinhole K with the focal length times n and the lens's own model
    (opencv k1, k2, p1, p2, k3 / fisheye k1..k4) fitted by least squares to the exact port mapping
    over the image. Tools without a port model (cv2.solvePnP, BOP) can use it; rms_px and max_px say
    how far it is from the exact mapping."""
    n = camera.housing.ior
    K = np.array(camera.K, np.float64)
    K_w = K.copy()
    K_w[0, 0] *= n
    K_w[1, 1] *= n
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, grid), np.linspace(0, camera.height - 1, grid))
    uv = np.column_stack([u.ravel(), v.ravel()])
    xy, ok = pixel_rays(uv, camera)
    xy, uv = xy[ok], uv[ok]
    target = (uv - K_w[:2, 2]) / np.diag(K_w)[:2]  # distorted normalized coordinates under K_w
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    if camera.distortion.model == "fisheye":
        r = np.sqrt(r2)
        theta = np.arctan(r)
        theta_d = np.hypot(target[:, 0], target[:, 1])
        keep = r > 1e-9
        A = np.column_stack([theta[keep] ** (2 * i + 3) for i in range(4)])
        coeffs = np.linalg.lstsq(A, theta_d[keep] - theta[keep], rcond=None)[0]
        model = Distortion(model="fisheye", coeffs=coeffs.tolist())
    else:
        # x_d = x (1 + k1 r2 + k2 r4 + k3 r6) + 2 p1 x y + p2 (r2 + 2 x2), y_d likewise: linear in the coefficients
        ax = np.column_stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3])
        ay = np.column_stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3])
        b = np.concatenate([target[:, 0] - x, target[:, 1] - y])
        coeffs = np.linalg.lstsq(np.vstack([ax, ay]), b, rcond=None)[0]
        model = Distortion(model="opencv", coeffs=coeffs.tolist())  # k1, k2, p1, p2, k3
    residual = np.linalg.norm(project(np.column_stack([xy, np.ones(len(xy))]), K_w, model) - uv, axis=1)
    return {
        "K": K_w.tolist(),
        "distortion": model.model_dump(),
        "rms_px": float(np.sqrt(np.mean(residual**2))),
        "max_px": float(residual.max()),
    }
