"""Simulated raw RGB-D sensor depth (`depth_raw.png`): pure numpy/OpenCV, no bpy.

Two models (recipe `SensorDepth.model`):

``"rule"`` — fast, rule-based, in the style of ClearGrasp / TransCG: where the first surface is
transparent (M_tr), an active depth sensor returns **nothing** (0), the glass **surface**, or a
depth **behind** it; the choice is drawn per transparent object and per region of it (random
Voronoi cells of about ``region_px``² pixels) with recipe-set probabilities. A behind return comes
from the geometry along the camera ray: a mix, drawn per region, of the front surface and either
the glass' far side (its back wall, ``depth_exit``) or the first opaque surface behind the glass
(``depth_behind``) — a real D435's reading through glass sits a few centimetres behind the front
surface, not on the far background. Every returned depth
then goes through a named **sensor profile**: depth-dependent Gaussian noise σ(z) = a·z² + b,
disparity quantization (stereo sensors: z -> d = f·B/z rounded to the subpixel step -> f·B/d),
min/max range, dropout near depth discontinuities, random speckle holes, and 16-bit millimetres.
Entry point: :func:`simulate_raw_depth`.

``"stereo"`` — physically based active stereo (in the spirit of DREDS): the renderer renders a
left and a right infrared image of a projected dot pattern (:func:`dot_pattern`, the right camera
from :func:`right_camera`), and :func:`stereo_depth` runs OpenCV semi-global block matching on the
pair and converts disparity to depth. :func:`stereo_raw_depth` applies the profile's range and
millimetre encoding. Entry points: :func:`dot_pattern`, :func:`right_camera`, :func:`stereo_raw_depth`.

Output convention of both: uint16 millimetres, 0 = invalid (no return), like RealSense / Kinect
depth PNGs. ``depth.exr`` (ground truth) stays the first-surface depth.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from generator.recipe import SENSOR_PROFILES, SensorDepth, SensorProfile, TransparentResponse
from generator.rng import Stream, rng_for

# outcome codes of simulate(): what the sensor did at each pixel
OPAQUE, MISSING, BEHIND, SURFACE = 0, 1, 2, 3


def sensor_rng(seed: int, index: int) -> np.random.Generator:
    """The sensor model's random stream of sample `index` (independent of scene/view/render streams)."""
    return rng_for(seed, index, Stream.SENSOR)


# -- rule model ----------------------------------------------------------------------------------
@dataclass
class SensorResult:
    raw_mm: np.ndarray  # uint16 HxW, millimetres (profile depth_unit_m), 0 = invalid
    outcome: np.ndarray  # uint8 HxW: OPAQUE / MISSING / BEHIND / SURFACE (before noise and dropout)
    composite_m: np.ndarray  # float32 HxW: what the sensor aimed at, before noise (0 = nothing)

    def stats(self, mask_tr: np.ndarray) -> dict:
        tr = np.asarray(mask_tr) > 0
        n = max(int(tr.sum()), 1)
        return {
            "transparent_px": int(tr.sum()),
            "transparent_missing": float((self.outcome[tr] == MISSING).sum() / n),
            "transparent_behind": float((self.outcome[tr] == BEHIND).sum() / n),
            "transparent_surface": float((self.outcome[tr] == SURFACE).sum() / n),
            "valid_fraction": float((self.raw_mm > 0).mean()),
        }


def _obj_fields(o: Any) -> tuple[int, bool]:
    if isinstance(o, dict):
        return int(o["id"]), bool(o["transparent"])
    return int(o.id), bool(o.transparent)


def _regions(pixels: np.ndarray, region_px: int, rng: np.random.Generator) -> np.ndarray:
    """Label (0..k-1) of each of the (N, 2) pixel coordinates: Voronoi cells of random seeds."""
    n = len(pixels)
    k = max(1, int(round(n / float(region_px) ** 2)))
    if k == 1:
        return np.zeros(n, int)
    from scipy.spatial import cKDTree  # noqa: PLC0415 - scipy loads only where the rule model draws its regions (generator.labels stays numpy-only)

    seeds = pixels[rng.choice(n, size=k, replace=False)]
    return cKDTree(seeds).query(pixels)[1]


@dataclass
class Outcomes:
    """What the rule draws per pixel of M_tr (per region of it): the outcome, and for BEHIND pixels
    which surface the return comes from and how far along the ray towards it."""

    code: np.ndarray  # uint8 HxW: OPAQUE / MISSING / BEHIND / SURFACE
    far_side: np.ndarray  # bool HxW: the target is the glass' far side (else the first opaque surface behind)
    mix: np.ndarray  # float32 HxW: 0 = the front surface ... 1 = the target


def transparent_outcomes(
    mask_obj: np.ndarray, mask_tr: np.ndarray, objects: Iterable, rule: TransparentResponse, rng: np.random.Generator
) -> Outcomes:
    """Outcome per pixel: MISSING / BEHIND / SURFACE on M_tr, OPAQUE elsewhere, with each BEHIND
    region's target (``rule.far_side``) and mix (uniform in ``rule.mix``).

    Drawn per transparent object (sorted by id; M_tr pixels of other ids form one extra group) and
    per Voronoi region of it, with probabilities ``rule.missing / behind / surface``.
    """
    mask_obj, tr = np.asarray(mask_obj), np.asarray(mask_tr) > 0
    out = Outcomes(
        np.zeros(mask_obj.shape, np.uint8), np.zeros(mask_obj.shape, bool), np.zeros(mask_obj.shape, np.float32)
    )
    p = np.array([rule.missing, rule.behind, rule.surface], float)
    p = p / p.sum()
    codes = np.array([MISSING, BEHIND, SURFACE], np.uint8)
    ids = sorted(i for i, transparent in map(_obj_fields, objects) if transparent)
    groups = [tr & (mask_obj == i) for i in ids] + [tr & ~np.isin(mask_obj, ids)]
    for group in groups:
        v, u = np.nonzero(group)
        uniform = rng.random() < rule.object_uniform  # drawn for every group: the stream does not depend on areas
        first = rng.choice(3, p=p)
        if not len(v):
            continue
        if uniform:
            labels, draws = np.zeros(len(v), int), np.array([first])
        else:
            labels = _regions(np.stack([u, v], 1).astype(float), rule.region_px, rng)
            draws = rng.choice(3, size=labels.max() + 1, p=p)
        far = rng.random(len(draws)) < rule.far_side
        mix = rng.uniform(rule.mix[0], rule.mix[1], len(draws))
        out.code[v, u] = codes[draws[labels]]
        out.far_side[v, u] = far[labels]
        out.mix[v, u] = mix[labels]
    return out


def behind_return(
    depth: np.ndarray, depth_behind: np.ndarray, depth_exit: np.ndarray | None, outcomes: Outcomes
) -> np.ndarray:
    """Depth a BEHIND pixel returns: ``front + mix · (target - front)`` along the ray, the target
    being the glass' far side (``depth_exit``) or the first opaque surface behind it
    (``depth_behind``); 0 where that target is missing (nothing behind the glass). Without
    ``depth_exit`` (a renderer that has no far side) every target is ``depth_behind``."""
    behind = np.asarray(depth_behind, np.float64)
    exit_ = behind if depth_exit is None else np.nan_to_num(np.asarray(depth_exit, np.float64))
    target = np.where(outcomes.far_side & (exit_ > 0), exit_, behind)
    z = depth + outcomes.mix * (target - depth)
    return np.where((target > 0) & (depth > 0), z, 0.0)


def discontinuities(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels whose 4-neighbour has a relative depth jump > threshold (both depths > 0)."""
    z = np.asarray(depth, float)
    edge = np.zeros(z.shape, bool)
    for a, b in (
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    ):
        za, zb = z[a], z[b]
        jump = (za > 0) & (zb > 0) & (np.abs(za - zb) > threshold * np.minimum(za, zb))
        edge[a] |= jump
        edge[b] |= jump
    return edge


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0 or not mask.any():
        return mask
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def apply_profile(depth_m: np.ndarray, profile: SensorProfile, fx: float, rng: np.random.Generator) -> np.ndarray:
    """Noise, disparity quantization, range, edge dropout and speckle holes -> uint16 counts.

    ``depth_m``: float HxW metres of what the sensor aims at, 0 = no return. Random draws are
    always made for the full image, so the stream does not depend on the content.
    """
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 0.0)
    h, w = z.shape
    gauss = rng.standard_normal(z.shape)
    drop_u = rng.random(z.shape)
    hole_u = rng.random(z.shape)
    noisy = z + gauss * profile.sigma(z)
    if profile.baseline_m > 0 and profile.subpixel > 0:
        fb = fx * profile.native_width / w * profile.baseline_m
        with np.errstate(divide="ignore"):
            d = np.where(noisy > 0, fb / np.where(noisy > 0, noisy, 1.0), 0.0)
        dq = np.round(d / profile.subpixel) * profile.subpixel
        noisy = np.where(dq > 0, fb / np.where(dq > 0, dq, 1.0), 0.0)
    ok = valid & (noisy >= profile.min_depth_m) & (noisy <= profile.max_depth_m)
    if profile.edge_dropout > 0:
        band = _dilate(discontinuities(z, profile.edge_threshold), profile.edge_width_px)
        ok &= ~(band & (drop_u < profile.edge_dropout))
    if profile.hole_density > 0:
        ok &= ~_dilate(hole_u < profile.hole_density, profile.hole_radius_px)
    counts = np.rint(np.where(ok, noisy, 0.0) / profile.depth_unit_m)
    return np.clip(counts, 0, 65535).astype(np.uint16)


def simulate(
    depth: np.ndarray,
    depth_behind: np.ndarray | None,
    mask_obj: np.ndarray,
    mask_tr: np.ndarray,
    objects: Iterable,
    K: np.ndarray,
    rng: np.random.Generator,
    settings: SensorDepth | None = None,
    depth_exit: np.ndarray | None = None,
) -> SensorResult:
    """Rule-model raw depth of one sample, with the per-pixel outcome (see :func:`simulate_raw_depth`)."""
    settings = settings or SensorDepth()
    depth = np.asarray(depth, np.float64)
    for name, other in (("depth_behind", depth_behind), ("depth_exit", depth_exit)):
        if other is not None and np.shape(other) != depth.shape:
            raise ValueError(f"{name} {np.shape(other)} and depth {depth.shape} differ in shape")
    outcomes = transparent_outcomes(mask_obj, mask_tr, objects, settings.transparent, rng)
    behind = np.zeros_like(depth) if depth_behind is None else np.nan_to_num(np.asarray(depth_behind, np.float64))
    through = behind_return(depth, behind, depth_exit, outcomes)
    code = outcomes.code
    composite = np.where(code == MISSING, 0.0, np.where(code == BEHIND, through, depth))
    composite = np.where(np.isfinite(composite) & (composite > 0), composite, 0.0)
    raw = apply_profile(composite, settings.sensor, float(np.asarray(K)[0][0]), rng)
    return SensorResult(raw_mm=raw, outcome=code, composite_m=composite.astype(np.float32))


def simulate_raw_depth(
    depth: np.ndarray,
    depth_behind: np.ndarray | None,
    mask_obj: np.ndarray,
    mask_tr: np.ndarray,
    objects: Iterable,
    K: np.ndarray,
    rng: np.random.Generator,
    settings: SensorDepth | None = None,
    depth_exit: np.ndarray | None = None,
) -> np.ndarray:
    """Raw sensor depth, uint16 (profile units, millimetres for every shipped profile), 0 = invalid.

    depth         float32 HxW metres, GT first-surface z-depth (``labels.clean_depth``), 0 = no surface
    depth_behind  float32 HxW metres, z-depth of the first *non-transparent* surface (the scene
                  rendered with transparent materials/objects hidden), 0 = nothing; None = unknown:
                  every transparent region then returns 0 (its BEHIND outcome has nothing to return)
    mask_obj      uint16 HxW instance ids; mask_tr uint8 HxW 0/1 transparent first surface
    objects       meta.json ``objects`` (dicts) or SceneObjects: ``id`` and ``transparent``
    K             3x3 intrinsics of the render (fx rescales disparity quantization)
    rng           a seeded numpy Generator, e.g. ``sensor_rng(recipe.seed, sample_index)``
    depth_exit    float32 HxW metres, z-depth of the glass' far side along each ray (the last
                  transparent surface before the first opaque one), 0 = none; None = unknown:
                  every BEHIND return then aims at depth_behind
    """
    return simulate(depth, depth_behind, mask_obj, mask_tr, objects, K, rng, settings, depth_exit).raw_mm


def raw_to_metres(raw: np.ndarray, profile: SensorProfile | str = "realsense_d435") -> np.ndarray:
    """uint16 counts -> float32 metres (0 stays 0)."""
    profile = SENSOR_PROFILES[profile] if isinstance(profile, str) else profile
    return (np.asarray(raw, np.float64) * profile.depth_unit_m).astype(np.float32)


def sensor_meta(settings: SensorDepth, result: SensorResult | None = None, mask_tr=None) -> dict:
    """The meta.json entry ``depth_raw`` for a sample."""
    entry = {
        "model": settings.model,
        "profile": settings.profile,
        "unit_m": settings.sensor.depth_unit_m,
        "invalid": 0,
        "settings": settings.model_dump(mode="json"),
        "profile_params": settings.sensor.model_dump(mode="json"),
    }
    if result is not None and mask_tr is not None:
        entry["stats"] = result.stats(mask_tr)
    return entry


# -- active stereo helpers -------------------------------------------------------------------------
def dot_pattern(
    width: int, height: int, rng: np.random.Generator, density: float = 0.12, dot_px: float = 1.0
) -> np.ndarray:
    """float32 HxW in [0, 1]: a pseudo-random dot pattern for the IR projector's texture.

    Dots sit on a jittered random set of pixel centres (``density`` of the pixels), drawn as
    Gaussian spots of radius ``dot_px``; same rng state -> same pattern.
    """
    n = int(round(density * width * height))
    xs = rng.uniform(0, width, n)
    ys = rng.uniform(0, height, n)
    amp = rng.uniform(0.6, 1.0, n)
    img = np.zeros((height, width), np.float64)
    np.add.at(img, (np.clip(ys.astype(int), 0, height - 1), np.clip(xs.astype(int), 0, width - 1)), amp)
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    sigma = max(dot_px / 2.0, 0.3)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma)
    peak = img.max()
    return (img / peak if peak > 0 else img).astype(np.float32)


def right_camera(cam_to_world: np.ndarray, baseline_m: float) -> np.ndarray:
    """OpenCV camera-to-world of the right IR camera: the left one moved +baseline along its x axis.

    The left IR camera is the RGB camera itself (so raw depth is pixel-aligned with the RGB image),
    both share K and orientation (a rectified pair), disparity = x_left - x_right = fx·B/z.
    """
    T = np.eye(4)
    T[0, 3] = baseline_m
    return np.asarray(cam_to_world, float) @ T


def ir_to_uint8(ir: np.ndarray, percentile: float = 99.5) -> np.ndarray:
    """Linear IR radiance (HxW or HxWx3) -> uint8 for block matching (scaled to its percentile)."""
    x = np.asarray(ir, np.float64)
    if x.ndim == 3:
        x = x[..., :3].mean(axis=-1)
    x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    if x.dtype == np.uint8:
        return x
    top = np.percentile(x, percentile) if x.size else 1.0
    return np.clip(x / (top if top > 0 else 1.0) * 255.0, 0, 255).astype(np.uint8)


def disparity_search(fx: float, baseline_m: float, min_depth_m: float, max_depth_m: float) -> tuple[int, int]:
    """SGBM's (minDisparity, numDisparities) for depths in [min_depth_m, max_depth_m]: d = fx·B/z."""
    fb = fx * baseline_m
    d_min = int(np.floor(fb / max_depth_m))
    d_max = int(np.ceil(fb / max(min_depth_m, 1e-6)))
    return d_min, max(16, int(np.ceil((d_max - d_min + 1) / 16.0)) * 16)


def ir_margin(fx: float, baseline_m: float, min_depth_m: float, max_depth_m: float) -> int:
    """Columns the IR pair is rendered wider on the left than the RGB image: SGBM leaves its leftmost
    minDisparity + numDisparities columns without a match. A RealSense's depth imagers see wider than
    its colour camera (87° vs 69° horizontally on a D435), so depth aligned to colour has no such band."""
    d_min, num = disparity_search(fx, baseline_m, min_depth_m, max_depth_m)
    return d_min + num


def stereo_depth(
    left_ir: np.ndarray,
    right_ir: np.ndarray,
    fx: float,
    baseline_m: float,
    *,
    min_depth_m: float = 0.2,
    max_depth_m: float = 10.0,
    block_size: int = 5,
    uniqueness: int = 10,
    speckle_window: int = 100,
    speckle_range: int = 2,
) -> np.ndarray:
    """Depth (float32 metres, 0 = invalid) of the left view of a rectified IR pair via StereoSGBM.

    left_ir / right_ir: HxW (or HxWx3) images, uint8 or linear float (scaled with ``ir_to_uint8``).
    fx: focal length in pixels of the pair; baseline_m: right camera at +baseline along x.
    The disparity search covers [fx·B/max_depth, fx·B/min_depth]; z = fx·B/d.
    """
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    left = left_ir if np.asarray(left_ir).dtype == np.uint8 and np.ndim(left_ir) == 2 else ir_to_uint8(left_ir)
    right = right_ir if np.asarray(right_ir).dtype == np.uint8 and np.ndim(right_ir) == 2 else ir_to_uint8(right_ir)
    fb = fx * baseline_m
    d_min, num = disparity_search(fx, baseline_m, min_depth_m, max_depth_m)
    num = min(num, max(16, (left.shape[1] // 16) * 16))
    channels = 1
    sgbm = cv2.StereoSGBM_create(
        minDisparity=d_min,
        numDisparities=num,
        blockSize=block_size,
        P1=8 * channels * block_size**2,
        P2=32 * channels * block_size**2,
        disp12MaxDiff=1,
        uniquenessRatio=uniqueness,
        speckleWindowSize=speckle_window,
        speckleRange=speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM,
    )
    disp = sgbm.compute(np.ascontiguousarray(left), np.ascontiguousarray(right)).astype(np.float32) / 16.0
    ok = disp > max(d_min, 0) - 1e-6
    ok &= disp > 0
    with np.errstate(divide="ignore"):
        depth = np.where(ok, fb / np.where(ok, disp, 1.0), 0.0)
    depth = np.where((depth >= min_depth_m) & (depth <= max_depth_m), depth, 0.0)
    return depth.astype(np.float32)


def stereo_raw_depth(
    left_ir: np.ndarray,
    right_ir: np.ndarray,
    K: np.ndarray,
    settings: SensorDepth | None = None,
    width: int | None = None,
) -> np.ndarray:
    """Stereo-model raw depth: SGBM on the rendered IR pair -> uint16 profile units (mm), 0 = invalid.

    width: the RGB image's width when the pair was rendered wider on the left (:func:`ir_margin`);
    the depth keeps its rightmost `width` columns, pixel-aligned with the RGB image."""
    settings = settings or SensorDepth(model="stereo")
    p, s = settings.sensor, settings.stereo
    baseline = s.baseline_m or p.baseline_m or 0.050
    z = stereo_depth(
        left_ir,
        right_ir,
        float(np.asarray(K)[0][0]),
        baseline,
        min_depth_m=max(p.min_depth_m, 1e-3),
        max_depth_m=p.max_depth_m,
        block_size=s.block_size,
        uniqueness=s.uniqueness,
        speckle_window=s.speckle_window,
        speckle_range=s.speckle_range,
    )
    if width is not None and z.shape[1] > width:
        z = z[:, z.shape[1] - width :]
    return np.clip(np.rint(z / p.depth_unit_m), 0, 65535).astype(np.uint16)
