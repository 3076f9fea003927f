"""Raw render passes -> the labels trainers read (pure numpy: testable without Blender)."""

from __future__ import annotations

import numpy as np

TRANSPARENT_PASS_INDEX = 1  # must match the material pass index the Cycles adapter sets
FIRST_SURFACE_TOL = 1e-4  # relative: a content's depth this close to the scene's is the first surface


def object_mask(object_index: np.ndarray) -> np.ndarray:
    """uint16 instance ids of the first surface each pixel sees, 0 = background."""
    return np.rint(np.nan_to_num(object_index)).clip(0, 65535).astype(np.uint16)


def transparent_mask(material_index: np.ndarray, mask_obj: np.ndarray) -> np.ndarray:
    """uint8 1 where the first surface hit has a transparent material (always inside mask_obj)."""
    hit_transparent = np.rint(np.nan_to_num(material_index)) == TRANSPARENT_PASS_INDEX
    return (hit_transparent & (mask_obj > 0)).astype(np.uint8)


def clean_depth(depth: np.ndarray, mask_obj: np.ndarray) -> np.ndarray:
    """float32 metres, 0 where no surface; never inf/NaN."""
    valid = (mask_obj > 0) & np.isfinite(depth) & (depth > 0) & (depth < 1e9)
    return np.where(valid, depth, 0.0).astype(np.float32)


def camera_normals(normal_world: np.ndarray, cam_to_world: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """World-space normals -> unit normals in the OpenCV camera frame; zero where `valid` is False."""
    rotation = np.asarray(cam_to_world, float)[:3, :3]
    n = np.nan_to_num(normal_world).reshape(-1, 3) @ rotation  # == R^T n per pixel
    length = np.linalg.norm(n, axis=1, keepdims=True)
    ok = valid.reshape(-1) & (length[:, 0] > 1e-6)
    n = np.where(ok[:, None], n / np.maximum(length, 1e-12), 0.0)
    return n.reshape(normal_world.shape).astype(np.float32)


def visible_pixels(mask_obj: np.ndarray, ids) -> dict[int, int]:
    counts = np.bincount(mask_obj.ravel(), minlength=max(ids, default=0) + 1)
    return {int(i): int(counts[i]) for i in ids}


def content_mask(
    content_index,
    mask_obj: np.ndarray,
    mask_tr: np.ndarray,
    vessels: dict[int, int],
    depth: np.ndarray | None = None,
    content_depth: np.ndarray | None = None,
) -> np.ndarray:
    """uint16 ids of the contents (liquids, solids) each pixel sees, 0 = none: where the contents
    rendered alone are hit and either the first surface is transparent and the content's vessel
    (its glass, or a liquid, which carries the vessel's id in mask_obj) or the content itself is the
    first surface (its depth equals the scene's; an opaque solid seen through the opening, or a spoon
    above the rim, under its own id). `vessels`: content id -> vessel id. An opaque label or another
    object in front hides the content."""
    if content_index is None:
        return np.zeros_like(mask_obj, dtype=np.uint16)
    ids = object_mask(content_index).astype(np.int64)
    vessel_of = np.zeros(max(max(vessels, default=0), int(ids.max())) + 1, np.int64)
    for content, vessel in vessels.items():
        vessel_of[content] = vessel
    ours = ids > 0
    seen = ours & (mask_obj == vessel_of[ids]) & (mask_tr > 0)
    if depth is not None and content_depth is not None:
        first = (depth > 0) & (np.abs(content_depth - depth) <= FIRST_SURFACE_TOL * depth)
        seen |= ours & first & ((mask_obj == vessel_of[ids]) | (mask_obj == ids))
    return np.where(seen, ids, 0).astype(np.uint16)


def content_depth(depth, mask_content: np.ndarray) -> np.ndarray:
    """float32 z-depth of the contents' first surface where mask_content is set (seen through the
    glass, TransProteus' content depth), 0 elsewhere."""
    if depth is None:
        return np.zeros(mask_content.shape, np.float32)
    return clean_depth(depth, mask_content)


def make_labels(raw, cam_to_world) -> dict[str, np.ndarray]:
    """All per-pixel labels of one sample from the transparent render's passes."""
    mask_obj = object_mask(raw.object_index)
    depth = clean_depth(raw.depth, mask_obj)
    return {
        "mask_obj": mask_obj,
        "mask_tr": transparent_mask(raw.material_index, mask_obj),
        "depth": depth,
        "normal": camera_normals(raw.normal_world, cam_to_world, depth > 0),
    }
