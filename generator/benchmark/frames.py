"""RGB-D frames as the benchmark sees them, and the one resampling that brings any frame (real or
rendered) to the model's camera: same focal length in pixels, same image size, principal point
honoured. Pure numpy + OpenCV."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Plausible metric depth of a tabletop RGB-D frame: a median outside this range means the file was
# read in the wrong unit (millimetres as metres, or the reverse).
DEPTH_RANGE_M = (0.05, 20.0)


class BenchmarkInputError(ValueError):
    """Input the benchmark cannot use: the message names the file or folder and what is missing."""


@dataclass
class Frame:
    """One RGB-D frame: colour, raw sensor depth and ground truth in metres (0 = none), the
    transparent-region mask and, where known, the object mask and the intrinsics of these pixels."""

    name: str
    rgb: np.ndarray  # uint8 (H, W, 3) RGB
    raw: np.ndarray  # float32 (H, W) metres, 0 = no return
    gt: np.ndarray  # float32 (H, W) metres, 0 = no label
    mask_tr: np.ndarray  # bool (H, W): Ω_tr
    mask_obj: np.ndarray | None = None  # bool (H, W): objects, table excluded
    K: np.ndarray | None = None  # 3x3, pixels of this frame

    @property
    def size(self) -> tuple[int, int]:
        return self.rgb.shape[1], self.rgb.shape[0]


def check_units(depth: np.ndarray, what: str) -> None:
    """Refuse a depth map whose median valid value is not a plausible distance in metres."""
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise BenchmarkInputError(f"{what}: no valid depth (every pixel is 0 or not finite)")
    median = float(np.median(depth[valid]))
    lo, hi = DEPTH_RANGE_M
    if not lo <= median <= hi:
        raise BenchmarkInputError(
            f"{what}: median depth {median:.4g} m is outside {lo}-{hi} m: wrong unit? "
            "(ClearGrasp EXRs hold metres, TransCG PNGs uint16 millimetres)"
        )


def clean_depth(depth: np.ndarray) -> np.ndarray:
    """float32 metres with NaN, inf and negatives set to 0 (= no value)."""
    d = np.asarray(depth, np.float32)
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def check_resamplable(frame: Frame, size: tuple[int, int]) -> None:
    """A frame without intrinsics can only be used at the model's size: nothing to resample it by."""
    if frame.K is None and frame.size != tuple(size):
        raise BenchmarkInputError(
            f"{frame.name}: {frame.size[0]}x{frame.size[1]} differs from the model's {size[0]}x{size[1]} and "
            "the frame has no intrinsics to resample it by (camera_intrinsics.yaml / camera_intrinsics/*.npy)"
        )


def camera_affine(src_K: np.ndarray, K: np.ndarray) -> np.ndarray:
    """2x3 map of pixel centres from the camera ``src_K`` to ``K`` (same rays): x' = sx*x + tx."""
    src_K, K = np.asarray(src_K, np.float64), np.asarray(K, np.float64)
    sx, sy = K[0, 0] / src_K[0, 0], K[1, 1] / src_K[1, 1]
    return np.array([[sx, 0.0, K[0, 2] - sx * src_K[0, 2]], [0.0, sy, K[1, 2] - sy * src_K[1, 2]]])


def from_camera(image: np.ndarray, src_K: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The inverse of ``to_camera`` for a smooth float map: ``image`` (in camera ``K``) seen by the
    frame's camera ``src_K`` at ``size`` = (W, H), bilinear; what ``K`` did not cover is 0."""
    M = camera_affine(src_K, K)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(np.asarray(image, np.float32), M, tuple(size), flags=flags, borderValue=0)


def to_camera(frame: Frame, K: np.ndarray, size: tuple[int, int]) -> Frame:
    """``frame`` as seen by the pinhole camera ``K`` at ``size`` = (W, H): scaled per axis so its focal
    lengths in pixels match K's, then shifted so its principal point lands on K's; pixels the source
    does not cover get depth 0 and black.

    Colour is area-averaged, depth and masks take the nearest sample (a mixed depth at an edge is
    a surface that does not exist). A frame already at ``size`` with the same K comes back as is.
    Without its own K a frame is only accepted at ``size`` (there is nothing to resample by)."""
    W, H = size
    K = np.asarray(K, np.float64)
    check_resamplable(frame, size)
    if frame.K is None:
        return frame
    src = np.asarray(frame.K, np.float64)
    if frame.size == (W, H) and np.allclose(src, K, atol=1e-6):
        return frame
    M = camera_affine(src, K)
    sx, sy, tx, ty = M[0, 0], M[1, 1], M[0, 2], M[1, 2]
    rgb = frame.rgb
    M_rgb = M
    if sx < 1 or sy < 1:  # downscale: area-average first so colour is not aliased
        h, w = rgb.shape[:2]
        small = cv2.resize(rgb, (max(1, round(w * sx)), max(1, round(h * sy))), interpolation=cv2.INTER_AREA)
        ax, ay = small.shape[1] / w, small.shape[0] / h
        # resize put source x at small (x + 0.5) * a - 0.5; compose that with M
        M_rgb = np.array([[sx / ax, 0.0, sx * (0.5 / ax - 0.5) + tx], [0.0, sy / ay, sy * (0.5 / ay - 0.5) + ty]])
        rgb = small
    rgb = cv2.warpAffine(rgb, M_rgb, (W, H), flags=cv2.INTER_LINEAR, borderValue=0)

    def nearest(a: np.ndarray) -> np.ndarray:
        dtype = a.dtype
        out = cv2.warpAffine(a.astype(np.float32), M, (W, H), flags=cv2.INTER_NEAREST, borderValue=0)
        return out.astype(dtype)

    return Frame(
        name=frame.name,
        rgb=rgb,
        raw=nearest(frame.raw),
        gt=nearest(frame.gt),
        mask_tr=nearest(frame.mask_tr.astype(np.uint8)) > 0,
        mask_obj=None if frame.mask_obj is None else nearest(frame.mask_obj.astype(np.uint8)) > 0,
        K=K.copy(),
    )


def fill_holes(depth: np.ndarray, levels: int = 8) -> np.ndarray:
    """Depth with every 0 replaced by the mean of the valid depth around it (push-pull: a pyramid of
    valid-weighted means, holes filled from the finest level that has data). The classic
    non-learned completion, and the model's starting point."""
    d = np.asarray(depth, np.float32)
    valid = (d > 0).astype(np.float32)
    if valid.all() or not valid.any():
        return d.copy()
    pyramid = [(d * valid, valid)]
    for _ in range(levels):
        s, w = pyramid[-1]
        if min(s.shape) < 2:
            break
        size = (max(1, s.shape[1] // 2), max(1, s.shape[0] // 2))
        pyramid.append(
            (cv2.resize(s, size, interpolation=cv2.INTER_AREA), cv2.resize(w, size, interpolation=cv2.INTER_AREA))
        )
    s, w = pyramid[-1]
    filled = np.where(w > 0, s / np.maximum(w, 1e-12), 0.0).astype(np.float32)
    for s, w in reversed(pyramid[:-1]):
        up = cv2.resize(filled, (s.shape[1], s.shape[0]), interpolation=cv2.INTER_LINEAR)
        here = np.where(w > 0, s / np.maximum(w, 1e-12), 0.0)
        filled = np.where(w > 0.999, here, w * here + (1 - w) * up).astype(np.float32)
    return np.where(d > 0, d, filled).astype(np.float32)


RGB_MEAN, RGB_STD = 0.45, 0.25
INPUT_CHANNELS = ("r", "g", "b", "filled_raw_m", "raw_valid")


def network_inputs(frame: Frame) -> np.ndarray:
    """float32 (5, H, W): normalised colour, hole-filled raw depth in metres, raw validity."""
    rgb = (frame.rgb.astype(np.float32) / 255.0 - RGB_MEAN) / RGB_STD
    raw = np.asarray(frame.raw, np.float32)
    return np.concatenate(
        [rgb.transpose(2, 0, 1), fill_holes(raw)[None], (raw > 0).astype(np.float32)[None]], axis=0
    ).astype(np.float32)
