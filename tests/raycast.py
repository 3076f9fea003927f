"""An independent ray caster for checking renders: float64 Moller-Trumbore in numpy.

It shares nothing with the renderers: it reads the stored PLY meshes, poses them with
object_to_world and shoots one ray per pixel centre from K and cam_to_world (its own pinhole maths,
`world_to_pixels` and `pinhole_rays`, also serve the tests that check poses against K).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from generator.scene.objects.meshes import load_ply


def world_to_pixels(K: np.ndarray, cam_to_world: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points (N,3) -> pixel coordinates (N,2) and camera z-depth (N,)."""
    world_to_cam = np.linalg.inv(cam_to_world)
    pc = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    uv = pc @ np.asarray(K).T
    return uv[:, :2] / uv[:, 2:3], pc[:, 2]


def pinhole_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int):
    """Per-pixel ray origins and world directions through pixel centres (row-major), scaled so that
    camera z = 1 (the ray parameter t is z-depth), and the camera-frame directions."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d_cam = pix @ np.linalg.inv(K).T
    d_world = d_cam @ np.asarray(cam_to_world)[:3, :3].T
    origins = np.broadcast_to(np.asarray(cam_to_world)[:3, 3], d_world.shape)
    return origins, d_world, d_cam


def _ray_hits(origin: np.ndarray, dirs: np.ndarray, tri: np.ndarray, budget: int):
    """Möller-Trumbore of rays origin + t*dirs against tri (T,3,3), in batches of rays: yields
    (first ray index, t of shape (rays, T) with inf where a ray misses a triangle)."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    s = origin - v0  # the rays share one origin: s and q are per triangle
    q = np.cross(s, e1)
    t_num = np.einsum("tk,tk->t", e2, q)
    step = max(1, budget // max(1, len(tri)))
    for a in range(0, len(dirs), step):
        d = dirs[a : a + step]
        p = np.cross(d[:, None, :], e2[None])
        det = np.einsum("rtk,tk->rt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            u = np.einsum("tk,rtk->rt", s, p) * inv
            v = (d @ q.T) * inv
            t = t_num[None] * inv
        yield a, np.where((np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9), t, np.inf)


def intersect(origin: np.ndarray, dirs: np.ndarray, tri: np.ndarray, budget: int = 1 << 21):
    """Nearest hit t (inf if none) and triangle index of rays origin + t*dirs against tri (T,3,3)."""
    t_best, i_best = np.full(len(dirs), np.inf), np.full(len(dirs), -1)
    for a, t in _ray_hits(origin, dirs, tri, budget):
        j = np.argmin(t, axis=1)
        tj = t[np.arange(len(j)), j]
        better = tj < t_best[a : a + len(t)]
        t_best[a : a + len(t)][better] = tj[better]
        i_best[a : a + len(t)][better] = j[better]
    return t_best, i_best


def farthest(origin: np.ndarray, dirs: np.ndarray, tri: np.ndarray, t_max: np.ndarray, budget: int = 1 << 21):
    """Farthest hit t (0 if none) of rays origin + t*dirs against tri (T,3,3) with t < t_max per ray."""
    far = np.zeros(len(dirs))
    for a, t in _ray_hits(origin, dirs, tri, budget):
        far[a : a + len(t)] = np.where(t < t_max[a : a + len(t), None], t, 0.0).max(axis=1)
    return far


def cast_far_side(root: Path, meta: dict) -> np.ndarray:
    """Per pixel whose first surface is transparent: z-depth of the farthest transparent surface in
    front of the first opaque one (what a sensor's return can come from inside the glass), else 0."""
    K, c2w = np.array(meta["K"]), np.array(meta["cam_to_world"])
    w, h = meta["width"], meta["height"]
    front, _, transparent, _ = cast(root, meta)
    behind = cast(root, meta, skip_transparent=True)[0]
    _, dirs, _ = pinhole_rays(K, c2w, w, h)
    rays = np.flatnonzero(transparent.ravel() & (front.ravel() > 0))
    t_max = np.where(behind.ravel() > 0, behind.ravel(), np.inf)[rays]
    far = front.ravel().copy() * transparent.ravel()
    for obj in meta["objects"]:
        verts, faces, part = load_ply(Path(root) / obj["mesh"])
        glass = np.array([mat["transparent"] for mat in obj["materials"]])[part]
        if not glass.any():
            continue
        m = np.array(obj["object_to_world"])
        world = verts.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        far[rays] = np.maximum(far[rays], farthest(c2w[:3, 3], dirs[rays], world[faces[glass]], t_max))
    return far.reshape(h, w)


def cast_contents(root: Path, meta: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """References of the content labels from the stored meshes: (mask_content: per pixel the id of
    the content the ray meets, where the scene's first surface is transparent and the content's
    vessel (or a liquid in it), or the content itself; depth_content: that content's first-hit z-depth
    there; depth_empty: the first-hit z-depth with the contents left out), 0 elsewhere."""
    depth, ids, transparent, _ = cast(root, meta)
    contents = [o for o in meta["objects"] if o.get("inside")]
    alone_objects = [{**o, "inside": None, "reaches_out": False} for o in contents]
    depth_alone, alone, _, _ = cast(root, {**meta, "objects": alone_objects})
    vessel = {o["id"]: o["inside"] for o in contents}
    seen = np.vectorize(lambda c: vessel.get(int(c), -1))(alone)
    itself = (np.abs(depth - depth_alone) <= 1e-6 * depth) & ((ids == seen) | (ids == alone))
    mask = np.where((alone > 0) & (((ids == seen) & transparent) | itself), alone, 0)
    empty = cast(root, {**meta, "objects": [o for o in meta["objects"] if not o.get("inside")]})[0]
    return mask, np.where(mask > 0, depth_alone, 0.0), empty


def cast(root: Path, meta: dict, skip_transparent: bool = False):
    """Per-pixel (z-depth, object id, transparent flag, camera-frame face normal) of the first hit;
    with `skip_transparent`, transparent faces are ignored (what a depth sensor sees behind glass)."""
    K, c2w = np.array(meta["K"]), np.array(meta["cam_to_world"])
    w, h = meta["width"], meta["height"]
    origins, dirs, _ = pinhole_rays(K, c2w, w, h)  # dirs scaled so that camera z = 1: t is z-depth
    eye = c2w[:3, 3]
    depth, ids = np.full(w * h, np.inf), np.zeros(w * h, int)
    transparent, normal = np.zeros(w * h, bool), np.zeros((w * h, 3))
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    u, v = u.ravel(), v.ravel()
    for obj in meta["objects"]:
        verts, faces, part = load_ply(Path(root) / obj["mesh"])
        flags = np.array([mat["transparent"] for mat in obj["materials"]])
        if skip_transparent:
            keep = ~flags[part]
            faces, part = faces[keep], part[keep]
            if not len(faces):
                continue
        m = np.array(obj["object_to_world"])
        world = verts.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        rays = _rays_near(K, c2w, world, u, v)
        if not len(rays):
            continue
        tri = world[faces]
        t, j = intersect(eye, dirs[rays], tri)
        closer = t < depth[rays]
        hit = rays[closer]
        depth[hit] = t[closer]
        # a content within its vessel (a liquid, a pill) is the vessel in mask_obj; a spoon reaching out is itself
        ids[hit] = obj["id"] if obj.get("reaches_out") else obj.get("inside") or obj["id"]
        transparent[hit] = flags[part[j[closer]]]
        n = np.cross(tri[j[closer], 1] - tri[j[closer], 0], tri[j[closer], 2] - tri[j[closer], 0])
        n = (n / np.linalg.norm(n, axis=1, keepdims=True)) @ c2w[:3, :3]
        n *= -np.sign(np.sum(n * (dirs[hit] @ c2w[:3, :3]), axis=1, keepdims=True))  # face the camera
        normal[hit] = n
    depth[~np.isfinite(depth)] = 0
    return depth.reshape(h, w), ids.reshape(h, w), transparent.reshape(h, w), normal.reshape(h, w, 3)


def _rays_near(K, c2w, world, u, v, pad=2):
    """Pixels inside the projected bounding box of an object (all pixels if it straddles the camera)."""
    lo, hi = world.min(0), world.max(0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv, z = world_to_pixels(K, c2w, corners)
    if np.any(z <= 1e-6):
        return np.arange(len(u))
    (u0, v0), (u1, v1) = uv.min(0) - pad, uv.max(0) + pad
    return np.flatnonzero((u >= u0) & (u <= u1) & (v >= v0) & (v <= v1))
