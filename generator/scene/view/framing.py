"""Framing (recipe `camera.framing`, docs/camera.md): how far the camera stands and what it keeps in view.

A view is framed on the bounding sphere of the scene's objects (the pose plate and what stands on it
in marker scenes): the camera distance makes the sphere span a drawn share of the image height, and
a view that shows too little of the transparent objects, or too few whole markers, is redrawn.

Image-height shares are measured through the camera's own projection (`camera.project`: lens
distortion and a flat-port housing included), so they are shares of pixels, not of a pinhole's
tangent. Pure numpy; no rng here (sampling.py draws, this module measures).
"""

from __future__ import annotations

import numpy as np

from generator.scene.view.camera import pixel_rays, project

# angular radii of the share table, 0.25 degree steps (linear interpolation is exact to ~1e-5 here)
_ANGLES = np.radians(np.linspace(0.0, 89.0, 357))
FILL_TOLERANCE = 0.02  # an achieved fill this close (relative) to the recipe's range counts as inside it


def enabled(settings) -> bool:
    """Whether recipe `camera.framing` does anything: a fill, or a minimum to redraw for."""
    return settings.fill is not None or settings.min_visible > 0 or settings.min_markers > 0


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, radius): the points' bounding-box centre (the unframed look-at point) and the
    distance from it to the farthest point. Not the minimal sphere, but at most sqrt(3) x its radius
    and the same point the camera looked at before framing existed."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    centre = (points.min(0) + points.max(0)) / 2
    return centre, float(np.linalg.norm(points - centre, axis=1).max())


def _share_curve(camera) -> tuple[np.ndarray, np.ndarray]:
    """(angular radius, image-height share) of a sphere on the optical axis, up to where the share
    stops growing (a lens folding back, a flat port's critical angle)."""
    t = np.tan(_ANGLES)
    down, up = (np.column_stack([np.zeros_like(t), s * t, np.ones_like(t)]) for s in (1.0, -1.0))
    v = project(np.concatenate([down, up]), camera.K, camera.distortion, camera.housing)[:, 1]
    share = (v[: len(t)] - v[len(t) :]) / camera.height
    growing = np.isfinite(share) & (np.diff(share, prepend=-1.0) > 0)
    stop = len(share) if growing.all() else int(np.argmin(growing))
    return _ANGLES[:stop], share[:stop]


def distance_for_fill(camera, radius: float, fill: float) -> float:
    """Distance from the sphere's centre at which the sphere spans `fill` of the image height
    (the pinhole case: tan(asin(r / d)) = fill * tan(vfov / 2))."""
    angles, share = _share_curve(camera)
    angle = float(np.interp(fill, share, angles))  # beyond the lens's range: its widest angle
    return radius / np.sin(max(angle, 1e-9))


def fill_at(camera, radius: float, distance: float) -> float | None:
    """Image-height share of a sphere seen centred from `distance`; None with the camera inside it."""
    if distance <= radius:
        return None
    angles, share = _share_curve(camera)
    return float(np.interp(np.arcsin(radius / distance), angles, share))


def world_to_camera(camera, points: np.ndarray) -> np.ndarray:
    w2c = np.linalg.inv(np.asarray(camera.cam_to_world, np.float64))
    return np.asarray(points, np.float64).reshape(-1, 3) @ w2c[:3, :3].T + w2c[:3, 3]


def in_image(camera, points_world: np.ndarray) -> np.ndarray:
    """Which world points land inside the image (pixel centres -0.5 .. size - 0.5) in front of the
    camera. Points outside the field seen through the image corners are out even where a
    distortion polynomial folds them back into the image."""
    pc = world_to_camera(camera, points_world)
    inside = pc[:, 2] > camera.clip_start
    if not inside.any():
        return inside
    front = pc[inside]
    uv = project(front, camera.K, camera.distortion, camera.housing)
    w, h = camera.width, camera.height
    ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5)
    ok &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    reach = _corner_reach(camera)
    if reach is not None:
        ok &= np.hypot(front[:, 0], front[:, 1]) / front[:, 2] <= reach
    inside[np.flatnonzero(inside)] = ok
    return inside


def _corner_reach(camera) -> float | None:
    """Largest normalized radius of the scene rays through the image corners, with 1 % to spare
    (None where a corner has no ray, e.g. a fisheye's invalid corners)."""
    w, h = camera.width, camera.height
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    xy, ok = pixel_rays(corners, camera)
    return float(np.hypot(xy[:, 0], xy[:, 1]).max() * 1.01) if ok.all() else None


def visible_share(camera, points_world: np.ndarray | None) -> float | None:
    """Share of the transparent objects' surface points inside the image (None: there are none).
    Occlusion is not counted: this is what the frame includes, not what the render shows."""
    if points_world is None or not len(points_world):
        return None
    return float(np.mean(in_image(camera, points_world)))


def markers_in_view(camera, marker_meta: dict | None) -> int | None:
    """Markers of the pose plate with all 4 corners inside the image, on the plate side facing the
    camera (None: no plate)."""
    if not marker_meta:
        return None
    plate = np.asarray(marker_meta["plate_to_world"], np.float64)
    normal, eye = plate[:3, 2], np.asarray(camera.cam_to_world, np.float64)[:3, 3]
    corners = np.asarray([m["corners_world"] for m in marker_meta["markers"]], np.float64).reshape(-1, 4, 3)
    facing = (eye - corners.mean(1)) @ normal > 0
    whole = in_image(camera, corners.reshape(-1, 3)).reshape(-1, 4).all(1)
    return int(np.sum(facing & whole))


def fill_in_range(fill: float | None, allowed: tuple[float, float] | None) -> float:
    """1 with the achieved fill inside the recipe's range (or no range), else how close it came (< 1)."""
    if allowed is None:
        return 1.0
    if fill is None:
        return 0.0
    lo, hi = allowed[0] * (1 - FILL_TOLERANCE), allowed[1] * (1 + FILL_TOLERANCE)
    return 1.0 if lo <= fill <= hi else min(fill / lo, hi / fill)


def score(fill_ok: float, visible: float | None, markers: int | None, settings) -> tuple[bool, float]:
    """(every minimum met, how close the view came: the sum of each criterion's share of its target,
    each at most 1). Views compare by this tuple; the best one drawn is kept."""
    parts = [fill_ok]
    if settings.min_visible > 0:
        parts.append(1.0 if visible is None else min(1.0, visible / settings.min_visible))
    if settings.min_markers > 0:
        parts.append(min(1.0, (markers or 0) / settings.min_markers))
    return all(p >= 1.0 for p in parts), float(sum(parts))
