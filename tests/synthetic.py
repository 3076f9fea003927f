"""Opacify datasets without a render engine, for the tests that need *a* dataset rather than Cycles' pixels.

`write_dataset(recipe, root)` writes what `opacify run` writes (meshes, environments, shard tars and
their records, manifest.json, .opacify/recipe.json) through the same code: the scene sampler, the
sample encoder (generator.dataset.encode) and the dataset layer's shard and manifest writers. Only
the render is replaced, by `zbuffer_render`: a numpy z-buffer of the stored meshes. Its depth,
normals, instance and material ids are exact for the meshes and poses meta.json records (so exports
that reproject the meshes, e.g. BOP, agree with the masks); its images are Lambert shading times a
world-space pattern (texture a few pixels wide, so crops and shifts show), and the transparent image
and its metallic twin differ exactly on glass. The tiny recipe's dataset takes about a second.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from raycast import intersect

from generator.dataset.encode import encode_sample
from generator.dataset.manifest import write_manifest, write_recipe_state
from generator.dataset.plan import plan_keys, shard_plans
from generator.dataset.shards import write_shard
from generator.labels.masks import TRANSPARENT_PASS_INDEX
from generator.recipe import Recipe
from generator.render.base import RawRender
from generator.scene.assets import DatasetStore
from generator.scene.objects.meshes import load_ply
from generator.scene.sampling import describe, sample_scene

NO_HIT = 1e10  # Cycles' z-depth where a ray hits nothing ("huge"; the labels turn it into 0)
NEAR = 1e-3  # triangles closer to the camera plane than this are ray-cast, not projected
LIGHT = np.array([0.3, -0.4, 0.866])  # world direction towards a distant light
PATTERN_M = 0.02  # period of the surface pattern (2 cm: a few pixels at the tiny recipes' sizes)
BACKGROUND = np.array([0.30, 0.35, 0.40], np.float32)  # linear RGB where nothing is hit
RENDERER_INFO = {"renderer": "synthetic", "device_used": "cpu"}


def write_dataset(recipe: Recipe, root: Path) -> Path:
    """A complete dataset of `recipe` in `root`, as `opacify run` would leave it (no lens, no water)."""
    root = Path(root)
    if recipe.camera.distortion.model != "none" or recipe.underwater.enabled:
        raise ValueError("the z-buffer is a pinhole camera in air: no distortion, no underwater recipes")
    store = DatasetStore(root)
    write_recipe_state(root, recipe)
    plans = shard_plans(recipe)
    builds = {}
    for plan in plans:
        samples = []
        for index, key in zip(plan.indices, plan_keys(plan), strict=True):
            scene_index, view_index = divmod(index, recipe.views_per_scene)
            if scene_index not in builds:
                builds[scene_index] = sample_scene(recipe, scene_index, store)
            desc = describe(recipe, builds[scene_index], view_index)
            raw = zbuffer_render(root, desc, behind="depth_raw" in recipe.outputs, opaque="opaque" in recipe.outputs)
            members = encode_sample(recipe, desc, raw, dict(raw.timings), dict(RENDERER_INFO))
            samples.append({"__key__": key, **members})
        write_shard(root, plan, samples, [])
    write_manifest(root, recipe, plans)
    return root


def zbuffer_render(root: Path, desc, behind: bool = False, opaque: bool = True) -> RawRender:
    """The passes a renderer gives for `desc`, from a z-buffer of its meshes (stored under `root`)."""
    t0 = time.perf_counter()
    scene = _Scene(root, desc)
    first, z = scene.first_hits(scene.triangles)
    t1 = time.perf_counter()
    seen_through, z_behind = scene.first_hits(~scene.glass)  # what lies behind the glass
    hit, tri = first >= 0, np.maximum(first, 0)
    glass = hit & scene.glass[tri]
    transparent = np.where(
        glass[:, None], 0.15 + 0.6 * scene.colour(seen_through, z_behind) * scene.tint[tri], scene.colour(first, z)
    )
    t2 = time.perf_counter()
    twin = scene.colour(first, z, metallic=desc.opaque_target) if opaque else None
    t3 = time.perf_counter()
    shape = (scene.h, scene.w)
    normal = np.where(hit[:, None], scene.normal[tri], 0.0)
    raw = RawRender(
        transparent=transparent.reshape(*shape, 3).astype(np.float32),
        opaque=None if twin is None else twin.reshape(*shape, 3).astype(np.float32),
        depth=_cycles_depth(z).reshape(shape),
        normal_world=normal.reshape(*shape, 3).astype(np.float32),
        object_index=np.where(hit, scene.object_id[tri], 0).reshape(shape).astype(np.float32),
        material_index=np.where(glass, TRANSPARENT_PASS_INDEX, 0).reshape(shape).astype(np.float32),
        timings={"build_s": t1 - t0, "render_transparent_s": t2 - t1, "render_opaque_s": t3 - t2},
    )
    if behind:
        raw.depth_behind = _cycles_depth(z_behind).reshape(shape)
        raw.depth_exit = scene.far_side(glass, z, z_behind).reshape(shape).astype(np.float32)
    if desc.render.per_object:
        raw.per_object_ids = [o.id for o in desc.objects]
        alone = [scene.first_hits(scene.object_id == i)[1] for i in raw.per_object_ids]
        raw.per_object_depth = np.stack([np.where(np.isfinite(z), z, 0).reshape(shape) for z in alone])
        raw.per_object_depth = raw.per_object_depth.astype(np.float32)
    return raw


class _Scene:
    """All triangles of a scene in world and camera coordinates, with what each one is made of."""

    def __init__(self, root: Path, desc):
        cam = desc.camera
        self.K, self.c2w = np.array(cam.K), np.array(cam.cam_to_world)
        self.w, self.h = cam.width, cam.height
        tris, ids, materials = [], [], []
        for obj in desc.objects:
            verts, faces, part = load_ply(Path(root) / obj.mesh)
            m = np.array(obj.object_to_world)
            tris.append((verts.astype(np.float64) @ m[:3, :3].T + m[:3, 3])[faces])
            ids.append(np.full(len(faces), obj.id))
            materials += [obj.materials[p] for p in part]
        self.world = np.concatenate(tris)
        self.triangles = np.ones(len(self.world), bool)
        self.object_id = np.concatenate(ids)
        self.glass = np.array([m.transparent for m in materials])
        self.base = np.array([m.base_color for m in materials])
        self.tint = np.where(self.glass[:, None], self.base, 1.0)
        eye, rotation = self.c2w[:3, 3], self.c2w[:3, :3]
        self.camera = (self.world - eye) @ rotation  # OpenCV camera frame, z forward
        n = np.cross(self.world[:, 1] - self.world[:, 0], self.world[:, 2] - self.world[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        towards_eye = eye - self.world.mean(1)
        self.normal = n * np.where(np.sum(n * towards_eye, axis=1, keepdims=True) < 0, -1.0, 1.0)

    def _hits(self, use: np.ndarray):
        """(pixel, z-depth, triangle) of every pixel centre covered by a triangle among `use`."""
        index = np.flatnonzero(use)
        front = (self.camera[index, :, 2] > NEAR).all(1)
        found = (self._project(index[front]), self._ray_cast(index[~front]))
        return tuple(np.concatenate(parts) for parts in zip(*found, strict=True))

    def far_side(self, glass_first: np.ndarray, z_first: np.ndarray, z_behind: np.ndarray) -> np.ndarray:
        """Per pixel whose first surface is glass: the z-depth of its farthest glass surface in front
        of the first opaque one (z_behind), 0 elsewhere."""
        pix, z, _ = self._hits(self.glass)
        keep = glass_first[pix] & (z < z_behind[pix])
        far = np.zeros(self.w * self.h)
        np.maximum.at(far, pix[keep], z[keep])
        return np.where(glass_first, np.maximum(far, np.where(np.isfinite(z_first), z_first, 0)), 0.0)

    def first_hits(self, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel (row-major): the nearest triangle among `use` (a mask; -1 where none) and its z-depth (inf)."""
        pix, z, tri = self._hits(use)
        best = np.full(self.w * self.h, -1)
        depth = np.full(self.w * self.h, np.inf)
        order = np.lexsort((z, pix))
        pixels, first = np.unique(pix[order], return_index=True)
        best[pixels], depth[pixels] = tri[order][first], z[order][first]
        return best, depth

    def colour(self, hits: np.ndarray, z: np.ndarray, metallic=None) -> np.ndarray:
        """Linear RGB of each pixel's surface (`first_hits`' result): Lambert under LIGHT times the
        pattern at the hit point; with `metallic`, glass wears that material."""
        tri, hit = np.maximum(hits, 0), hits >= 0
        base = self.base[tri]
        if metallic is not None:
            base = np.where(self.glass[tri][:, None], np.array(metallic.base_color), base)
        shade = 0.25 + 0.75 * np.abs(self.normal[tri] @ LIGHT)
        py, px = np.divmod(np.arange(self.w * self.h), self.w)
        point = self.c2w[:3, 3] + np.where(hit, z, 0)[:, None] * (self._pixel_dirs(px, py) @ self.c2w[:3, :3].T)
        pattern = 0.6 + 0.4 * np.cos(2 * np.pi / PATTERN_M * point.sum(1))  # stripes across every surface
        return np.where(hit[:, None], base * (shade * pattern)[:, None], BACKGROUND)

    def _pixel_dirs(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Camera-frame ray directions through pixel centres, scaled to z = 1 (ray t = z-depth)."""
        return np.stack([px, py, np.ones_like(px)], -1) @ np.linalg.inv(self.K).T

    def _project(self, index: np.ndarray):
        """Pixel centres inside each projected triangle, batched by the size of its pixel box."""
        cam = self.camera[index]
        uvw = cam @ self.K.T
        uv = uvw[..., :2] / uvw[..., 2:]
        lo = np.maximum(np.ceil(uv.min(1)), 0).astype(int)
        hi = np.minimum(np.floor(uv.max(1)), [self.w - 1, self.h - 1]).astype(int)
        size = (hi - lo).max(1) + 1  # <= 0: no pixel centre inside the box
        found = [(np.zeros(0, int), np.zeros(0), np.zeros(0, int))]
        side = 1
        while (size > side // 2).any():
            sel = np.flatnonzero((size <= side) & (size > side // 2))
            oy, ox = np.divmod(np.arange(side * side), side)
            px, py = lo[sel, 0, None] + ox, lo[sel, 1, None] + oy
            a, b, c = (uv[sel, k, None, :] for k in range(3))
            p = np.stack([px, py], -1).astype(float)
            edges = [_cross2(q - o, p - o) for o, q in ((a, b), (b, c), (c, a))]
            inside = ((edges[0] >= 0) & (edges[1] >= 0) & (edges[2] >= 0)) | (
                (edges[0] <= 0) & (edges[1] <= 0) & (edges[2] <= 0)
            )
            inside &= (px <= hi[sel, 0, None]) & (py <= hi[sel, 1, None])
            rows, cols = np.nonzero(inside)
            px, py = px[rows, cols], py[rows, cols]
            tri = cam[sel[rows]]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.sum(n * tri[:, 0], 1) / np.sum(n * self._pixel_dirs(px, py), 1)
            ok = np.isfinite(z) & (z > 0)
            found.append((py[ok] * self.w + px[ok], z[ok], index[sel[rows]][ok]))
            side *= 2
        return tuple(np.concatenate(parts) for parts in zip(*found, strict=True))

    def _ray_cast(self, index: np.ndarray):
        """Triangles that reach behind the camera: every pixel's ray against each of them."""
        if not len(index):
            return np.zeros(0, int), np.zeros(0), np.zeros(0, int)
        py, px = np.divmod(np.arange(self.w * self.h), self.w)
        dirs = self._pixel_dirs(px.astype(float), py.astype(float)) @ self.c2w[:3, :3].T
        t, j = intersect(self.c2w[:3, 3], dirs, self.world[index])
        hit = np.isfinite(t)
        return np.flatnonzero(hit), t[hit], index[j[hit]]


def _cycles_depth(z: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(z), z, NO_HIT).astype(np.float32)


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
