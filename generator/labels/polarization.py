"""Polarization maths on Stokes images (pure numpy).

Convention (also written into meta.json): angles are measured in the image plane from the image
+x axis (right), positive counter-clockwise as the image is displayed (towards image up, -y).
A linear polarizer at angle theta passes I_theta = (S0 + S1 cos 2theta + S2 sin 2theta) / 2, so
S1 = I0 - I90 and S2 = I45 - I135. AoLP = atan2(S2, S1) / 2 wrapped to [0, pi) radians;
DoLP = sqrt(S1^2 + S2^2) / S0 in [0, 1], 0 where S0 = 0.
"""

from __future__ import annotations

import numpy as np

POLARIZER_ANGLES_DEG = (0, 45, 90, 135)


class PolarizationUnavailable(RuntimeError):
    """No polarized Mitsuba variant can load here; the message names the fix."""


AOLP_CONVENTION = (
    "radians in [0, pi); from image +x (right), counter-clockwise as displayed "
    "(towards image up); S1 = I0 - I90, S2 = I45 - I135"
)


def polarizer_images(s0, s1, s2) -> dict[str, np.ndarray]:
    """The intensities behind ideal linear polarizers at 0/45/90/135 degrees (a DoFP sensor's four)."""
    out = {}
    for deg in POLARIZER_ANGLES_DEG:
        t = np.radians(2 * deg)
        out[f"I{deg}"] = (0.5 * (s0 + s1 * np.cos(t) + s2 * np.sin(t))).astype(np.float32)
    return out


def dolp(s0, s1, s2) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.sqrt(s1 * s1 + s2 * s2) / s0
    return np.clip(np.where(s0 > 1e-12, d, 0.0), 0.0, 1.0).astype(np.float32)


def aolp(s1, s2) -> np.ndarray:
    return np.mod(0.5 * np.arctan2(s2, s1), np.pi).astype(np.float32)


def mosaic(polarizers: dict[str, np.ndarray]) -> np.ndarray:
    """The raw frame of a 2x2 polarizer-array sensor (Sony IMX250MZR layout: 90 45 / 135 0)."""
    i0, i45, i90, i135 = (polarizers[f"I{d}"] for d in POLARIZER_ANGLES_DEG)
    h, w = i0.shape[:2]
    raw = np.zeros_like(i0)
    raw[0:h:2, 0:w:2], raw[0:h:2, 1:w:2] = i90[0:h:2, 0:w:2], i45[0:h:2, 1:w:2]
    raw[1:h:2, 0:w:2], raw[1:h:2, 1:w:2] = i135[1:h:2, 0:w:2], i0[1:h:2, 1:w:2]
    return raw


def fresnel_dolp(cos_i: np.ndarray, ior: float) -> np.ndarray:
    """DoLP of unpolarized light specularly reflected off a dielectric: (Rs - Rp) / (Rs + Rp)."""
    cos_i = np.clip(cos_i, 1e-6, 1.0)
    sin_t = np.sqrt(1 - cos_i**2) / ior
    cos_t = np.sqrt(np.clip(1 - sin_t**2, 0, 1))
    rs = ((cos_i - ior * cos_t) / (cos_i + ior * cos_t)) ** 2
    rp = ((cos_t - ior * cos_i) / (cos_t + ior * cos_i)) ** 2
    return (rs - rp) / (rs + rp)


def plane_distance(depth: np.ndarray, normal: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Seed Eq. (7) inverse: D(p) = depth(p) * (N(p) . K^-1 p~), camera-frame N; 0 where no surface."""
    rays = _rays(K, depth.shape)
    return (depth * np.sum(normal * rays, axis=-1)).astype(np.float32)


def depth_from_plane_distance(distance: np.ndarray, normal: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Seed Eq. (7): depth(p) = D(p) / (N(p) . K^-1 p~); 0 where undefined."""
    denom = np.sum(normal * _rays(K, distance.shape), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = distance / denom
    return np.where(np.abs(denom) > 1e-9, d, 0.0).astype(np.float32)


def _rays(K, shape) -> np.ndarray:
    h, w = shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    pix = np.stack([u, v, np.ones_like(u)], -1)
    return pix @ np.linalg.inv(np.asarray(K, float)).T
