"""Cycles adapter: SceneDescription -> linear RGB of the pair plus raw label passes (a RawRender).

`CyclesRenderer` owns the session: it runs inside a long-lived process (the bpy module, or a real
Blender via `blender -b -P`), the render setup is made once, each scene is built once and shared by
its views, and both images of the pair come from it by swapping materials. Depth, normals, object
and material ids come from the passes of the transparent render (generator.render.cycles.passes);
the depth behind the glass and the active-stereo IR pair (stereo_ir) are capabilities it fulfils in
the same render call. Materials and lights: generator.render.cycles.materials.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

if "embreex" in sys.modules:  # both ship libembree4.so.4; bpy needs its own, newer one loaded first
    raise ImportError(
        "bpy cannot load after embreex (trimesh's optional Embree backend): "
        "uninstall embreex (`pip uninstall embreex`) or import bpy before trimesh"
    )

import bpy
import numpy as np

from generator import storage
from generator.labels.masks import TRANSPARENT_PASS_INDEX
from generator.recipe import LightPaths, SensorDepth
from generator.render.base import CONTENT_DEPTHS, DEPTH_BEHIND, IR_PAIR, LABELS, RGB_PAIR, RawRender
from generator.render.cycles import compat, stereo_ir
from generator.render.cycles.geometry import blender_matrix, mesh_from_arrays
from generator.render.cycles.materials import (
    add_image,
    invisible_material,
    make_material,
    peel_material,
    scene_lights,
    set_peel_layer,
    water_scene,
)
from generator.render.cycles.passes import configure_passes, render_passes, samples_taken
from generator.render.cycles.surfaces import add_box_uvs, add_surface, needs_uvs
from generator.scene.description import Material, SceneDescription, SceneObject
from generator.scene.objects.meshes import load_ply
from generator.scene.set import environments
from generator.scene.view import lens
from generator.scene.view.camera import to_blender_camera

EXIT_LAYERS = 3  # surfaces peeled after the first: a thick-walled vessel has 4 along a ray through it


def _glass_hit(passes: dict[str, np.ndarray]) -> np.ndarray:
    """Pixels whose recorded surface is a transparent material (a real hit, not the background)."""
    depth = passes["Depth.V"]
    return (np.abs(passes["IndexMA.V"] - TRANSPARENT_PASS_INDEX) < 0.5) & (depth < 1e9) & (depth > 0)


class CyclesRenderer:
    """Renders SceneDescriptions. Headless (scene=None) it owns the whole Blender session and resets
    it to factory settings; given a scene (the add-on's preview), it builds only inside that scene
    and never purges the user's data. `sensor_depth`: the settings of the active-stereo sensor whose
    IR pair IR_PAIR renders."""

    capabilities = frozenset({LABELS, RGB_PAIR, DEPTH_BEHIND, IR_PAIR, CONTENT_DEPTHS})

    def __init__(
        self,
        dataset_dir: str | Path,
        threads: int = 0,
        device: str = "cpu",
        scene=None,
        sensor_depth: SensorDepth | None = None,
    ):
        self.dataset_dir = Path(dataset_dir)
        self.device = device
        self.sensor_depth = sensor_depth
        self._owns_session = scene is None
        self._tmp = Path(tempfile.mkdtemp(prefix="opacify-cycles-", dir=_fast_tmp()))
        self._built_key: str | None = None
        self._objects: list = []
        self._extras: list = []  # water box, caustics light
        self._lights: list = []  # recipe lights
        self._reliefs: list = []  # bump / normal-map nodes of library surfaces (flattened for labels)
        self._extra_materials: list = []
        self._materials: dict[int, list] = {}
        self._images: dict[str, object] = {}
        self._opaque_material = None
        self._lens: lens.RenderCamera | None = None  # the undistorted render + warp of a distorted camera
        self._lens_key = None
        if self._owns_session:
            bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene if scene is None else scene
        self._setup_render(threads)
        self._setup_compositor()
        self._setup_camera()
        self._setup_world()
        self.device_used = _setup_device(self.scene, device)

    # -- one-time setup -------------------------------------------------------------------
    def _setup_render(self, threads: int) -> None:
        s = self.scene
        s.render.engine = "CYCLES"
        s.render.resolution_percentage = 100
        s.render.film_transparent = False
        s.render.use_compositing = True
        if self._owns_session:  # per scene: _set_persistence
            s.render.use_persistent_data = False
        if threads > 0:
            s.render.threads_mode = "FIXED"
            s.render.threads = threads

    def _setup_compositor(self) -> None:
        self.passes_path = configure_passes(self.scene, self._tmp)  # every render writes its passes here

    def _setup_camera(self) -> None:
        cam = bpy.data.cameras.new("opacify_camera")
        self.camera = bpy.data.objects.new("opacify_camera", cam)
        self.scene.collection.objects.link(self.camera)
        self.scene.camera = self.camera

    def _setup_world(self) -> None:
        world = bpy.data.worlds.new("opacify_world")
        self.scene.world = world
        nodes, links = compat.node_tree(world).nodes, compat.node_tree(world).links
        nodes.clear()
        coords = nodes.new("ShaderNodeTexCoord")
        self._world_mapping = nodes.new("ShaderNodeMapping")
        self._world_texture = nodes.new("ShaderNodeTexEnvironment")
        self._world_background = nodes.new("ShaderNodeBackground")
        out = nodes.new("ShaderNodeOutputWorld")
        links.new(coords.outputs["Generated"], self._world_mapping.inputs["Vector"])
        links.new(self._world_mapping.outputs["Vector"], self._world_texture.inputs["Vector"])
        links.new(self._world_texture.outputs["Color"], self._world_background.inputs["Color"])
        links.new(self._world_background.outputs["Background"], out.inputs["Surface"])

    # -- per sample -----------------------------------------------------------------------
    def build(self, desc: SceneDescription) -> None:
        """Make the Blender scene show `desc` (objects once per scene, then camera and settings)."""
        scene_key = desc.model_dump_json(include={"objects", "environment", "scene_index", "water", "lights"})
        if scene_key != self._built_key:
            self._clear_scene()
            self._build_objects(desc.objects, outside_ior=desc.water.ior if desc.water else 1.0)
            if desc.water is not None:
                self._extras, self._extra_materials = water_scene(self.scene, desc.water)
            self._lights = scene_lights(self.scene, desc.lights)
            self._set_environment(desc)
            self._set_persistence(desc)
            self._built_key = scene_key
        self._set_camera(desc)
        self._set_render_params(desc)

    def forget_scene(self) -> None:
        """The next build() builds its scene anew, in a fresh Cycles session, as a new scene would."""
        self._built_key = None

    def _set_persistence(self, desc: SceneDescription) -> None:
        """Keep BVH and kernels between renders (same pixels, ~12 % less Cycles time) only in scenes
        without volumes. With persistent data, Cycles 5.0's volume octree segfaults
        (`ccl::VolumeManager::update_root_indices`) once the set of volume objects changes between
        renders - the metal swap of absorbing glass, the next scene. Each scene starts from
        a fresh Cycles session (turning the flag off frees what the previous scene kept), so its pixels
        never depend on what the process rendered before. A user's scene (the add-on) keeps its own
        setting unless the scene has volumes."""
        safe = not has_volumes(desc)
        if self._owns_session or not safe:
            self.scene.render.use_persistent_data = False
            self.scene.render.use_persistent_data = safe and self._owns_session

    def render(self, desc: SceneDescription, needs: frozenset[str] = frozenset({LABELS, RGB_PAIR})) -> RawRender:
        """The transparent image and its label passes, plus what `needs` asks for: the opaque twin
        (RGB_PAIR), the depth seen through the glass (DEPTH_BEHIND), the active-stereo IR pair (IR_PAIR)."""
        needs = frozenset(needs)
        if not needs <= self.capabilities:
            raise ValueError(f"Cycles cannot render {sorted(needs - self.capabilities)}")
        if IR_PAIR in needs and self.sensor_depth is None:
            raise ValueError("the IR pair (ir_pair) needs the renderer's sensor_depth settings")
        behind, opaque = DEPTH_BEHIND in needs, RGB_PAIR in needs
        t0 = time.perf_counter()
        self.build(desc)
        t1 = time.perf_counter()
        passes = self._render_once()
        # the labels from a 1-sample geometry pass: the render's own Normal pass averages each pixel's
        # samples (a silhouette blends two surfaces), so it would change with render.samples and the
        # adaptive sampling of render.quality; depth and ids are the first sample's in both
        labels = self._label_passes()
        passes.update({k: v for k, v in labels.items() if not k.startswith(("Image", "SampleCount"))})
        t2 = time.perf_counter()
        opaque_image, taken = None, {"transparent": samples_taken(passes, desc.render.samples)}
        if opaque:
            self._swap_materials(opaque=desc.opaque_target)
            try:
                with self._twin_settings(desc) as twin_samples:
                    twin = self._render_once()
                opaque_image, taken["opaque"] = twin["Image"][..., :3], samples_taken(twin, twin_samples)
            finally:
                self._swap_materials(opaque=None)
        t3 = time.perf_counter()
        depth_behind = self._render_behind(desc) if behind else None
        depth_exit = self._render_exit(passes) if behind else None
        t4 = time.perf_counter()
        per_object = self._render_per_object(desc) if desc.render.per_object else None
        t5 = time.perf_counter()
        has_contents = any(o.inside for o in desc.objects)
        contents = self._render_contents(desc) if has_contents else {}
        empty = self._render_empty(desc) if has_contents and CONTENT_DEPTHS in needs else None
        t6 = time.perf_counter()
        raw = RawRender(
            depth_behind=depth_behind,
            depth_exit=depth_exit,
            per_object_ids=None if per_object is None else [o.id for o in desc.objects],
            per_object_depth=per_object,
            content_index=contents.get("IndexOB.V"),
            content_depth=contents.get("Depth.V"),
            depth_empty=empty,
            samples_taken={k: v for k, v in taken.items() if v is not None} or None,
            transparent=passes["Image"][..., :3],
            opaque=opaque_image,
            depth=passes["Depth.V"],
            normal_world=np.stack([passes[f"Normal.{c}"] for c in "XYZ"], axis=-1),
            object_index=passes["IndexOB.V"],
            material_index=passes["IndexMA.V"],
            timings={
                "build_s": t1 - t0,
                "render_transparent_s": t2 - t1,
                "render_opaque_s": t3 - t2,
                **({"render_behind_s": t4 - t3} if behind else {}),
                **({"render_per_object_s": t5 - t4} if per_object is not None else {}),
                **({"render_contents_s": t6 - t5} if has_contents else {}),
            },
        )
        if IR_PAIR in needs:
            t7 = time.perf_counter()
            raw.ir_pair = stereo_ir.render_ir_pair(self, desc, self.sensor_depth)
            raw.timings["render_ir_pair_s"] = time.perf_counter() - t7
        return raw

    def _render_once(self) -> dict[str, np.ndarray]:
        passes = render_passes(self.scene, self.passes_path)
        if self._lens is not None:  # undistorted render at a margin -> the distorted image
            passes = lens.warp_passes(passes, self._lens)
        return passes

    @contextlib.contextmanager
    def _geometry_only(self):
        """Renders for depth and ids only: 1 sample, no denoising, the water hidden. Through a
        scattering medium a camera sample can scatter before any surface, and Cycles takes depth and
        ids from the first sample, leaving holes; the geometry (and the first sample, same seed) is
        the same without it. Without persistent data every render rebuilds the HDR's importance map
        (~1.5 s): the label passes skip it, since light sampling never changes the first hit."""
        cy, world = self.scene.cycles, self.scene.world.cycles
        saved = (cy.samples, cy.use_denoising, world.sampling_method)
        cy.samples, cy.use_denoising = 1, False
        if not self.scene.render.use_persistent_data:  # with it, the map is kept (changing it would rebuild)
            world.sampling_method = "NONE"
        for obj in self._extras:
            obj.hide_render = True
        strengths = [node.inputs["Strength"].default_value for node in self._reliefs]
        for node in self._reliefs:  # Cycles' Normal pass is the bumped shading normal: labels are geometric
            node.inputs["Strength"].default_value = 0.0
        try:
            yield
        finally:
            cy.samples, cy.use_denoising, world.sampling_method = saved
            for obj in self._extras:
                obj.hide_render = False
            for node, strength in zip(self._reliefs, strengths, strict=True):
                node.inputs["Strength"].default_value = strength

    def _label_passes(self) -> dict[str, np.ndarray]:
        """Depth, normal and ids of the scene from one sample, without the water and the relief (see
        _geometry_only): the same whatever render.samples and render.quality are."""
        with self._geometry_only():
            return self._render_once()

    def _render_contents(self, desc: SceneDescription) -> dict[str, np.ndarray]:
        """The contents (liquids) alone, everything else hidden, each under its own id: one geometry
        render whose ids say which content a pixel's ray meets (labels.masks.content_mask) and whose
        depth is the content's first surface (depth_content)."""
        saved = [(o.hide_render, o.pass_index) for o in self._objects]
        try:
            for obj, o in zip(self._objects, desc.objects, strict=True):
                obj.hide_render, obj.pass_index = o.inside is None, o.id
            with self._geometry_only():
                passes = self._render_once()
            return {k: passes[k].copy() for k in ("IndexOB.V", "Depth.V")}
        finally:
            for obj, (hidden, index) in zip(self._objects, saved, strict=True):
                obj.hide_render, obj.pass_index = hidden, index

    def _render_empty(self, desc: SceneDescription) -> np.ndarray:
        """z-depth of the scene with its contents hidden (the vessels empty), 0 where nothing is hit."""
        contents = [obj for obj, o in zip(self._objects, desc.objects, strict=True) if o.inside]
        saved = [obj.hide_render for obj in contents]
        try:
            for obj in contents:
                obj.hide_render = True
            with self._geometry_only():
                passes = self._render_once()
        finally:
            for obj, hidden in zip(contents, saved, strict=True):
                obj.hide_render = hidden
        depth = passes["Depth.V"]
        return np.where((passes["IndexOB.V"] > 0.5) & (depth < 1e9), depth, 0.0).astype(np.float32)

    def _render_per_object(self, desc: SceneDescription) -> np.ndarray:
        """Each object alone (the others hidden), 1 sample: its unoccluded z-depth I_n, 0 where it is
        not hit (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", Eq. 1-3).
        Transparent objects keep their material: I_n is the first surface."""
        hidden = [o.hide_render for o in self._objects]
        planes = []
        try:
            with self._geometry_only():
                for obj, o in zip(self._objects, desc.objects, strict=True):
                    for other in self._objects:
                        other.hide_render = other is not obj
                    p = self._render_once()
                    hit = (np.abs(p["IndexOB.V"] - o.id) < 0.5) & (p["Depth.V"] < 1e9) & (p["Depth.V"] > 0)
                    planes.append(np.where(hit, p["Depth.V"], 0.0).astype(np.float32))
        finally:
            for other, was_hidden in zip(self._objects, hidden, strict=True):
                other.hide_render = was_hidden
        return np.stack(planes)

    def _clear_scene(self) -> None:
        for obj in self._objects:
            mesh = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            bpy.data.meshes.remove(mesh, do_unlink=True)
        for mats in self._materials.values():
            for mat in mats:
                bpy.data.materials.remove(mat, do_unlink=True)
        if self._opaque_material is not None:
            bpy.data.materials.remove(self._opaque_material, do_unlink=True)
        for obj in self._extras + self._lights:  # the water box and caustics light of an underwater scene, lights
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            (bpy.data.meshes if isinstance(data, bpy.types.Mesh) else bpy.data.lights).remove(data, do_unlink=True)
        for mat in self._extra_materials:
            bpy.data.materials.remove(mat, do_unlink=True)
        self._extras, self._extra_materials, self._lights, self._reliefs = [], [], [], []
        self._objects, self._materials, self._opaque_material = [], {}, None
        if self._owns_session:  # never purge a user's unused data blocks
            bpy.data.orphans_purge(do_local_ids=True, do_linked_ids=True, do_recursive=True)

    def _build_objects(self, objects: list[SceneObject], outside_ior: float = 1.0) -> None:
        for desc in objects:
            vertices, faces, face_part = load_ply(storage.asset_path(self.dataset_dir, desc.mesh))
            mesh = mesh_from_arrays(desc.name, vertices, faces, face_part)
            obj = bpy.data.objects.new(desc.name, mesh)
            obj.pass_index = desc.mask_id  # a liquid is its vessel in mask_obj
            obj.matrix_world = blender_matrix(desc.object_to_world)
            materials = [make_material(f"{desc.name}_{i}", m, outside_ior) for i, m in enumerate(desc.materials)]
            for mat, m in zip(materials, desc.materials, strict=True):
                if m.image is not None:
                    add_image(compat.node_tree(mat), m, self.dataset_dir)
                if m.surface is not None:
                    self._reliefs += add_surface(compat.node_tree(mat), m, self.dataset_dir)
            if needs_uvs(desc.materials):
                add_box_uvs(mesh)
            for mat in materials:
                mesh.materials.append(mat)
            self.scene.collection.objects.link(obj)
            self._objects.append(obj)
            self._materials[len(self._objects) - 1] = materials

    def _swap_materials(self, opaque: Material | None, replacement=None) -> None:
        """Transparent materials -> the one metallic target, or `replacement`, or back (both None)."""
        if opaque is not None and self._opaque_material is None:
            self._opaque_material = make_material("opaque_target", opaque)
        swap_in = replacement if replacement is not None else self._opaque_material if opaque is not None else None
        for i, obj in enumerate(self._objects):
            for slot, mat in enumerate(self._materials[i]):
                if mat.pass_index == TRANSPARENT_PASS_INDEX:
                    obj.data.materials[slot] = swap_in if swap_in is not None else mat

    def _render_behind(self, desc: SceneDescription) -> np.ndarray:
        """Depth of the first non-transparent surface: transparent materials become a Transparent BSDF
        (alpha 0), which Cycles' depth pass looks through; one sample is enough for depth."""
        invisible = invisible_material()
        try:
            self._swap_materials(opaque=None, replacement=invisible)
            with self._geometry_only():
                passes = self._render_once()
        finally:
            self._swap_materials(opaque=None)
            bpy.data.materials.remove(invisible)
        depth = passes["Depth.V"]
        return np.where((passes["IndexOB.V"] > 0.5) & (depth < 1e9), depth, 0.0).astype(np.float32)

    def _render_exit(self, passes: dict[str, np.ndarray]) -> np.ndarray:
        """z-depth of the far side of the glass: the last transparent surface along each camera ray
        before the first opaque one (within EXIT_LAYERS surfaces after the first), 0 where the first
        surface is not transparent (the first surface itself where the ray meets one sheet of glass).
        Depth peeling, one 1-sample render per layer (materials.peel_material). `passes`: the sample's."""
        still_glass = _glass_hit(passes)
        exit_depth = np.where(still_glass, passes["Depth.V"], 0.0).astype(np.float32)
        if not still_glass.any():
            return exit_depth
        peel = peel_material()
        try:
            self._swap_materials(opaque=None, replacement=peel)
            with self._geometry_only():
                for layer in range(1, EXIT_LAYERS + 1):
                    set_peel_layer(peel, layer)
                    passes = self._render_once()
                    still_glass &= _glass_hit(passes)
                    exit_depth = np.where(still_glass, passes["Depth.V"], exit_depth).astype(np.float32)
                    if not still_glass.any():
                        break
        finally:
            self._swap_materials(opaque=None)
            bpy.data.materials.remove(peel)
        return exit_depth

    def _set_environment(self, desc: SceneDescription) -> None:
        env = desc.environment
        path = environments.resolve_environment(env, self.dataset_dir)  # raises naming a missing / changed map
        image = self._images.get(str(path))
        if image is None:
            if len(self._images) >= 16:  # bounded cache: free the oldest HDR
                bpy.data.images.remove(self._images.pop(next(iter(self._images))))
            image = bpy.data.images.load(str(path), check_existing=True)
            image.use_fake_user = True  # cached across scenes: orphans_purge must not free it
            self._images[str(path)] = image
        self._world_texture.image = image
        self._world_mapping.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(env.rotation_deg))
        self._world_background.inputs["Strength"].default_value = env.strength

    def _set_camera(self, desc: SceneDescription) -> None:
        c = desc.camera
        cam = self.camera.data
        cam.lens, cam.sensor_width, cam.sensor_height = c.focal_mm, c.sensor_width_mm, c.sensor_height_mm
        cam.sensor_fit, cam.shift_x, cam.shift_y = c.sensor_fit, c.shift_x, c.shift_y
        cam.clip_start, cam.clip_end = c.clip_start, c.clip_end
        self.camera.matrix_world = blender_matrix(to_blender_camera(np.array(c.cam_to_world)))
        self.scene.render.resolution_x, self.scene.render.resolution_y = c.width, c.height
        self._lens = None
        if lens.needs_warp(c):  # render a wider pinhole (in the water, behind a port), warp in _render_once
            key = c.model_dump_json(
                include={"width", "height", "K", "distortion", "housing", "sensor_width_mm", "sensor_height_mm"}
            )
            if key != self._lens_key:
                self._lens_rc, self._lens_key = lens.render_camera(c), key
            rc = self._lens = self._lens_rc
            cam.lens, cam.sensor_fit, cam.shift_x, cam.shift_y = rc.focal_mm, "AUTO", rc.shift_x, rc.shift_y
            self.scene.render.resolution_x, self.scene.render.resolution_y = rc.width, rc.height

    def _set_render_params(self, desc: SceneDescription) -> None:
        r, cy, q = desc.render, self.scene.cycles, desc.render.settings
        cy.samples = r.samples
        cy.seed = r.seed
        cy.filter_width = r.filter_width
        cy.use_denoising = r.denoise
        if self._owns_session or r.quality is not None:  # a user's scene (the add-on) keeps its own unless set
            cy.use_adaptive_sampling = q.noise_threshold is not None
            if q.noise_threshold is not None:
                cy.adaptive_threshold, cy.adaptive_min_samples = q.noise_threshold, q.min_samples
            cy.denoising_prefilter, cy.denoising_quality = q.denoise_prefilter.upper(), q.denoise_quality.upper()
            world = self.scene.world.cycles
            if q.environment_map is None:
                world.sampling_method = "AUTOMATIC"
            else:
                world.sampling_method, world.sample_map_resolution = "MANUAL", q.environment_map
        self._glass_paths = glass_light_paths(r, cy.diffuse_bounces)
        self._set_light_paths(self._glass_paths)
        cy.caustics_reflective = cy.caustics_refractive = r.caustics

    def _set_light_paths(self, paths: LightPaths) -> None:
        cy = self.scene.cycles
        cy.max_bounces, cy.diffuse_bounces = paths.max_bounces, paths.diffuse_bounces
        cy.glossy_bounces, cy.transmission_bounces = paths.glossy_bounces, paths.transmission_bounces
        cy.transparent_max_bounces = paths.transparent_bounces

    @contextlib.contextmanager
    def _twin_settings(self, desc: SceneDescription):
        """The opaque twin's own sample cap, noise threshold, denoiser prefilter and light-path limits
        while it renders (render.quality.opaque_*); yields its sample cap."""
        cy, q = self.scene.cycles, desc.render.settings
        adaptive = ("use_adaptive_sampling", "adaptive_threshold", "adaptive_min_samples")
        saved = {name: getattr(cy, name) for name in ("samples", "denoising_prefilter", *adaptive)}
        if q.opaque_light_paths is not None:
            self._set_light_paths(q.opaque_light_paths)
        if q.opaque_samples is not None:
            cy.samples = q.opaque_samples
        if q.opaque_noise_threshold is not None:
            cy.use_adaptive_sampling, cy.adaptive_threshold = True, q.opaque_noise_threshold
            cy.adaptive_min_samples = q.min_samples
        if q.opaque_denoise_prefilter is not None:
            cy.denoising_prefilter = q.opaque_denoise_prefilter.upper()
        try:
            yield cy.samples
        finally:
            for name, value in saved.items():
                setattr(cy, name, value)
            if q.opaque_light_paths is not None:
                self._set_light_paths(self._glass_paths)

    def release(self) -> None:
        """Stop managing the built scene but keep it (the add-on's preview): frees temp files only."""
        for image in self._images.values():
            image.use_fake_user = False
        self._objects, self._materials, self._images = [], {}, {}
        shutil.rmtree(self._tmp, ignore_errors=True)

    def close(self) -> None:
        self._clear_scene()
        for image in self._images.values():
            image.use_fake_user = False
        shutil.rmtree(self._tmp, ignore_errors=True)


def glass_light_paths(r, diffuse_bounces: int) -> LightPaths:
    """The transparent image's limits: the recipe's bounces, at least 8 transparent ones, glossy
    capped at 8, the scene's diffuse bounces (Blender's 4: what every dataset so far was rendered with)."""
    return LightPaths(
        max_bounces=r.max_bounces,
        diffuse_bounces=diffuse_bounces,
        glossy_bounces=min(r.max_bounces, 8),
        transmission_bounces=r.transmission_bounces,
        transparent_bounces=max(8, r.transmission_bounces),
    )


def has_volumes(desc: SceneDescription) -> bool:
    """Whether the scene has a volume shader: absorbing transparent materials or the water medium."""
    return desc.water is not None or any(
        m.transparent and (m.absorption_density > 0 or m.scattering_density > 0)
        for o in desc.objects
        for m in o.materials
    )


def _fast_tmp() -> str | None:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


def _setup_device(scene, device: str) -> str:
    """'gpu' uses OptiX/CUDA/HIP/oneAPI when present, else falls back to the CPU with a warning."""
    if device != "gpu":
        scene.cycles.device = "CPU"
        return "cpu"
    prefs = bpy.context.preferences.addons["cycles"].preferences
    for backend in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL"):
        try:
            prefs.compute_device_type = backend
        except TypeError:
            continue
        prefs.get_devices()
        gpus = [d for d in prefs.devices if d.type == backend]
        if gpus:
            for d in prefs.devices:
                d.use = d.type == backend
            scene.cycles.device = "GPU"
            return backend.lower()
    warnings.warn("no GPU device found for Cycles; rendering on the CPU", RuntimeWarning, stacklevel=2)
    scene.cycles.device = "CPU"
    return "cpu"
