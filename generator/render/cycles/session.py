"""Cycles adapter: SceneDescription -> linear RGB of the pair plus raw label passes.

The only module that imports bpy. It runs inside a long-lived process (the bpy module, or a real
Blender via `blender -b -P`): the render setup is made once, each scene is built once and
shared by its views, and both images of the pair come from it by swapping materials.
Depth, normals, object and material ids come from the passes of the transparent render.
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
from dataclasses import dataclass, field
from pathlib import Path

if "embreex" in sys.modules:  # both ship libembree4.so.4; bpy needs its own, newer one loaded first
    raise ImportError("bpy cannot load after embreex (trimesh's optional Embree backend): "
                      "uninstall embreex (`pip uninstall embreex`) or import bpy before trimesh")

import bpy
import numpy as np

from generator.scene import assets
from generator.scene import environments
from generator.scene import lens
from generator.scene.camera import to_blender_camera
from generator.codecs import read_exr
from generator.scene.meshes import load_ply
from generator.scene.description import Material, SceneDescription, SceneObject, Water
from generator.render.cycles import compat

from generator.labels.masks import TRANSPARENT_PASS_INDEX


@dataclass
class RawRender:
    """What one sample's two renders give, before label post-processing (all HxW[xC] float32)."""

    transparent: np.ndarray  # linear RGB
    opaque: np.ndarray | None  # linear RGB (None when the recipe's outputs have no opaque image)
    depth: np.ndarray  # Cycles z-depth; huge where nothing was hit
    normal_world: np.ndarray
    object_index: np.ndarray
    material_index: np.ndarray
    timings: dict = field(default_factory=dict)
    depth_behind: np.ndarray | None = None  # z-depth with transparent materials invisible (sensor models)
    ir_pair: tuple | None = None  # (left, right) IR images of the active-stereo sensor model
    per_object_ids: list | None = None  # object ids of per_object_depth's planes (desc.render.per_object)
    per_object_depth: np.ndarray | None = None  # (N, H, W) z-depth of each object rendered alone, 0 = miss


class CyclesRenderer:
    """Renders SceneDescriptions. Headless (scene=None) it owns the whole Blender session and resets
    it to factory settings; given a scene (the add-on's preview), it builds only inside that scene
    and never purges the user's data."""

    def __init__(self, dataset_dir: str | Path, threads: int = 0, device: str = "cpu", scene=None):
        self.dataset_dir = Path(dataset_dir)
        self.device = device
        self._owns_session = scene is None
        self._tmp = Path(tempfile.mkdtemp(prefix="opacify-cycles-", dir=_fast_tmp()))
        self._built_key: str | None = None
        self._objects: list = []
        self._extras: list = []  # water box, caustics light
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
        self._passes_path = configure_passes(self.scene, self._tmp)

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
        scene_key = desc.model_dump_json(include={"objects", "environment", "scene_index", "water"})
        if scene_key != self._built_key:
            self._clear_scene()
            self._build_objects(desc.objects, outside_ior=desc.water.ior if desc.water else 1.0)
            if desc.water is not None:
                self._build_water(desc.water)
            self._set_environment(desc)
            self._set_persistence(desc)
            self._built_key = scene_key
        self._set_camera(desc)
        self._set_render_params(desc)

    def _set_persistence(self, desc: SceneDescription) -> None:
        """Keep BVH and kernels between renders (same pixels, ~12 % less Cycles time) only in scenes
        without volumes. With persistent data, Cycles 5.0's volume octree segfaults
        (`ccl::VolumeManager::update_root_indices`) once the set of volume objects changes between
        renders - the metal swap of absorbing glass, the next scene (issue 19). Each scene starts from
        a fresh Cycles session (turning the flag off frees what the previous scene kept), so its pixels
        never depend on what the process rendered before. A user's scene (the add-on) keeps its own
        setting unless the scene has volumes."""
        safe = not has_volumes(desc)
        if self._owns_session or not safe:
            self.scene.render.use_persistent_data = False
            self.scene.render.use_persistent_data = safe and self._owns_session

    def render(self, desc: SceneDescription, behind: bool = False, opaque: bool = True) -> RawRender:
        """The pair (the transparent image only, without `opaque`) and label passes; with `behind`,
        also the depth seen through the glass."""
        t0 = time.perf_counter()
        self.build(desc)
        t1 = time.perf_counter()
        passes = self._render_once()
        if self._extras:  # under water: label passes from the same scene without the medium
            passes.update({k: v for k, v in self._label_passes().items() if not k.startswith("Image")})
        t2 = time.perf_counter()
        opaque_image = None
        if opaque:
            self._swap_materials(opaque=desc.opaque_target)
            try:
                opaque_image = self._render_once()["Image"][..., :3]
            finally:
                self._swap_materials(opaque=None)
        t3 = time.perf_counter()
        depth_behind = self._render_behind(desc) if behind else None
        t4 = time.perf_counter()
        per_object = self._render_per_object(desc) if desc.render.per_object else None
        return RawRender(
            depth_behind=depth_behind,
            per_object_ids=None if per_object is None else [o.id for o in desc.objects],
            per_object_depth=per_object,
            transparent=passes["Image"][..., :3],
            opaque=opaque_image,
            depth=passes["Depth.V"],
            normal_world=np.stack([passes[f"Normal.{c}"] for c in "XYZ"], axis=-1),
            object_index=passes["IndexOB.V"],
            material_index=passes["IndexMA.V"],
            timings={"build_s": t1 - t0, "render_transparent_s": t2 - t1, "render_opaque_s": t3 - t2,
                     **({"render_behind_s": t4 - t3} if behind else {}),
                     **({"render_per_object_s": time.perf_counter() - t4} if per_object is not None else {})},
        )

    def _render_once(self) -> dict[str, np.ndarray]:
        passes = render_passes(self.scene, self._passes_path)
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
        try:
            yield
        finally:
            cy.samples, cy.use_denoising, world.sampling_method = saved
            for obj in self._extras:
                obj.hide_render = False

    def _label_passes(self) -> dict[str, np.ndarray]:
        """Depth, normal and ids of the scene without the water (see _geometry_only)."""
        with self._geometry_only():
            return self._render_once()

    def _render_per_object(self, desc: SceneDescription) -> np.ndarray:
        """Each object alone (the others hidden), 1 sample: its unoccluded z-depth I_n, 0 where it is
        not hit (seed 004 Eq. 1-3). Transparent objects keep their material: I_n is the first surface."""
        hidden = [o.hide_render for o in self._objects]
        planes = []
        try:
            with self._geometry_only():
                for obj, o in zip(self._objects, desc.objects):
                    for other in self._objects:
                        other.hide_render = other is not obj
                    p = self._render_once()
                    hit = (np.abs(p["IndexOB.V"] - o.id) < 0.5) & (p["Depth.V"] < 1e9) & (p["Depth.V"] > 0)
                    planes.append(np.where(hit, p["Depth.V"], 0.0).astype(np.float32))
        finally:
            for other, was_hidden in zip(self._objects, hidden):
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
        for obj in self._extras:  # the water box and caustics light of an underwater scene
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            (bpy.data.meshes if isinstance(data, bpy.types.Mesh) else bpy.data.lights).remove(data, do_unlink=True)
        for mat in self._extra_materials:
            bpy.data.materials.remove(mat, do_unlink=True)
        self._extras, self._extra_materials = [], []
        self._objects, self._materials, self._opaque_material = [], {}, None
        if self._owns_session:  # never purge a user's unused data blocks
            bpy.data.orphans_purge(do_local_ids=True, do_linked_ids=True, do_recursive=True)

    def _build_objects(self, objects: list[SceneObject], outside_ior: float = 1.0) -> None:
        for desc in objects:
            vertices, faces, face_part = load_ply(assets.asset_path(self.dataset_dir, desc.mesh))
            mesh = _mesh_from_arrays(desc.name, vertices, faces, face_part)
            obj = bpy.data.objects.new(desc.name, mesh)
            obj.pass_index = desc.id
            obj.matrix_world = _matrix(desc.object_to_world)
            materials = [_make_material(f"{desc.name}_{i}", m, outside_ior) for i, m in enumerate(desc.materials)]
            for mat, m in zip(materials, desc.materials):
                if m.image is not None:
                    _add_image(compat.node_tree(mat), m, self.dataset_dir)
            for mat in materials:
                mesh.materials.append(mat)
            self.scene.collection.objects.link(obj)
            self._objects.append(obj)
            self._materials[len(self._objects) - 1] = materials

    def _build_water(self, water: Water) -> None:
        """The water box (volume shader only: Cycles passes rays and label passes through its
        boundary, and finds the camera inside it) and the caustics spot light."""
        lo, hi = np.array(water.box_min), np.array(water.box_max)
        corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
        quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
        mesh = bpy.data.meshes.new("opacify_water")
        mesh.from_pydata(corners.tolist(), [], quads)
        mat = bpy.data.materials.new("opacify_water")
        _water_volume(compat.node_tree(mat), water)
        mesh.materials.append(mat)
        obj = bpy.data.objects.new("opacify_water", mesh)
        self.scene.collection.objects.link(obj)
        self._extras = [obj]
        self._extra_materials = [mat]
        if water.caustics is not None:
            self._extras.append(_caustics_light(self.scene, water.caustics))

    def _swap_materials(self, opaque: Material | None, replacement=None) -> None:
        """Transparent materials -> the one metallic target, or `replacement`, or back (both None)."""
        if opaque is not None and self._opaque_material is None:
            self._opaque_material = _make_material("opaque_target", opaque)
        swap_in = replacement if replacement is not None else self._opaque_material if opaque is not None else None
        for i, obj in enumerate(self._objects):
            for slot, mat in enumerate(self._materials[i]):
                if mat.pass_index == TRANSPARENT_PASS_INDEX:
                    obj.data.materials[slot] = swap_in if swap_in is not None else mat

    def _render_behind(self, desc: SceneDescription) -> np.ndarray:
        """Depth of the first non-transparent surface: transparent materials become a Transparent BSDF
        (alpha 0), which Cycles' depth pass looks through; one sample is enough for depth."""
        invisible = bpy.data.materials.new("opacify_invisible")
        tree = compat.node_tree(invisible)
        tree.nodes.clear()
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(tree.nodes.new("ShaderNodeBsdfTransparent").outputs["BSDF"], out.inputs["Surface"])
        try:
            self._swap_materials(opaque=None, replacement=invisible)
            with self._geometry_only():
                passes = self._render_once()
        finally:
            self._swap_materials(opaque=None)
            bpy.data.materials.remove(invisible)
        depth = passes["Depth.V"]
        return np.where((passes["IndexOB.V"] > 0.5) & (depth < 1e9), depth, 0.0).astype(np.float32)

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
        self.camera.matrix_world = _matrix(to_blender_camera(np.array(c.cam_to_world)))
        self.scene.render.resolution_x, self.scene.render.resolution_y = c.width, c.height
        self._lens = None
        if lens.needs_warp(c):  # render a wider pinhole (in the water, behind a port), warp in _render_once
            key = c.model_dump_json(include={"width", "height", "K", "distortion", "housing", "sensor_width_mm",
                                             "sensor_height_mm"})
            if key != self._lens_key:
                self._lens_rc, self._lens_key = lens.render_camera(c), key
            rc = self._lens = self._lens_rc
            cam.lens, cam.sensor_fit, cam.shift_x, cam.shift_y = rc.focal_mm, "AUTO", rc.shift_x, rc.shift_y
            self.scene.render.resolution_x, self.scene.render.resolution_y = rc.width, rc.height

    def _set_render_params(self, desc: SceneDescription) -> None:
        r, cy = desc.render, self.scene.cycles
        cy.samples = r.samples
        cy.seed = r.seed
        cy.use_denoising = r.denoise
        cy.max_bounces = r.max_bounces
        cy.transmission_bounces = r.transmission_bounces
        cy.transparent_max_bounces = max(8, r.transmission_bounces)
        cy.glossy_bounces = min(r.max_bounces, 8)
        cy.caustics_reflective = cy.caustics_refractive = r.caustics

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


def has_volumes(desc: SceneDescription) -> bool:
    """Whether the scene has a volume shader: absorbing transparent materials or the water medium."""
    return desc.water is not None or any(
        m.transparent and m.absorption_density > 0 for o in desc.objects for m in o.materials)


def configure_passes(scene, directory: Path) -> Path:
    """Enable the label passes and a compositor whose File Output node writes them all to one
    multilayer EXR per render; returns that file's path."""
    scene.render.engine = "CYCLES"  # the Render Layers node offers the engine's passes
    layer = scene.view_layers[0]
    layer.use_pass_z = layer.use_pass_normal = True
    layer.use_pass_object_index = layer.use_pass_material_index = True
    scene.render.use_compositing = True
    tree, render_layers, file_output = compat.file_output_tree(scene)
    path = Path(compat.set_file_output_path(file_output, scene, str(directory), "passes"))
    file_output.format.color_depth = "32"
    file_output.format.exr_codec = "NONE"
    for socket, name, kind in compat.PASS_SOCKETS:
        compat.link_file_output(tree, render_layers.outputs[socket], file_output, name, kind)
    return path


def render_passes(scene, passes_path: Path) -> dict[str, np.ndarray]:
    """Render `scene` once; its compositor writes every pass to `passes_path` (a multilayer EXR)."""
    passes_path.unlink(missing_ok=True)
    with _quiet_stdout():  # Blender prints "Saved: ..." per render; keep the progress bar clean
        bpy.ops.render.render(write_still=False, scene=scene.name)
    if not passes_path.exists():
        raise RuntimeError(f"Cycles wrote no passes file {passes_path}")
    # Blender keeps rows bottom-up in memory, EXR files top-down: read_exr gives image order.
    return read_exr(passes_path)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (Blender's own logging) for the duration of a render."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _fast_tmp() -> str | None:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


def _matrix(rows):
    from mathutils import Matrix

    return Matrix([list(map(float, r)) for r in np.asarray(rows)])


def _mesh_from_arrays(name: str, vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray):
    """A Blender mesh with exactly the stored vertices and triangles (no re-triangulation)."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("material_index", face_part.astype(np.int32))
    mesh.update(calc_edges=True)
    mesh.shade_smooth()
    mesh.set_sharp_from_angle(angle=math.radians(35.0))  # smooth walls, crisp rims and box edges
    return mesh


def _make_material(name: str, m: Material, outside_ior: float = 1.0):
    """A Principled material; `outside_ior` is the medium around the object (water): Cycles has no
    nested media, so the surface gets the relative index of refraction."""
    mat = bpy.data.materials.new(name)
    mat.pass_index = TRANSPARENT_PASS_INDEX if m.transparent else 0
    tree = compat.node_tree(mat)
    bsdf = tree.nodes.get("Principled BSDF") or tree.nodes.new("ShaderNodeBsdfPrincipled")
    compat.set_principled(bsdf, base_color=m.base_color, metallic=m.metallic, roughness=m.roughness,
                          ior=max(m.ior / outside_ior, 1.01), transmission=m.transmission)
    if m.texture is not None:
        _add_texture(tree, bsdf, m)
    if m.transparent and m.absorption_density > 0:
        absorb = tree.nodes.new("ShaderNodeVolumeAbsorption")
        absorb.inputs["Color"].default_value = (*m.base_color, 1.0)
        absorb.inputs["Density"].default_value = m.absorption_density
        output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
        tree.links.new(absorb.outputs["Volume"], output.inputs["Volume"])
    return mat


def _water_volume(tree, water: Water) -> None:
    """Homogeneous absorption + Henyey-Greenstein scattering with per-channel coefficients.
    Cycles' coefficients are density * (1 - colour) (absorption) and density * colour (scatter)."""
    nodes, links = tree.nodes, tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    sigma_a, sigma_s = np.array(water.absorption), np.array(water.scattering)
    absorb = nodes.new("ShaderNodeVolumeAbsorption")
    d_a = max(float(sigma_a.max()), 1e-6)
    absorb.inputs["Density"].default_value = d_a
    absorb.inputs["Color"].default_value = (*(1.0 - sigma_a / d_a), 1.0)
    if sigma_s.max() <= 0:
        links.new(absorb.outputs["Volume"], out.inputs["Volume"])
        return
    scatter = nodes.new("ShaderNodeVolumeScatter")
    d_s = float(sigma_s.max())
    scatter.inputs["Density"].default_value = d_s
    scatter.inputs["Color"].default_value = (*(sigma_s / d_s), 1.0)
    scatter.inputs["Anisotropy"].default_value = water.anisotropy
    add = nodes.new("ShaderNodeAddShader")
    links.new(absorb.outputs["Volume"], add.inputs[0])
    links.new(scatter.outputs["Volume"], add.inputs[1])
    links.new(add.outputs["Shader"], out.inputs["Volume"])


def _caustics_light(scene, c) -> object:
    """A downward spot light whose emission is a web of bright lines (1 + sharp falloff from the
    Voronoi cell edges, over the light's direction vector): the look of caustics on the floor."""
    light = bpy.data.lights.new("opacify_caustics", "SPOT")
    light.energy, light.spot_size, light.spot_blend, light.shadow_soft_size = c.power_w, math.radians(140), 0.3, 0.0
    tree = compat.node_tree(light)
    nodes, links = tree.nodes, tree.links
    emission = next(n for n in nodes if n.type == "EMISSION")
    coords = nodes.new("ShaderNodeTexCoord")
    shift = nodes.new("ShaderNodeVectorMath")
    shift.inputs[1].default_value = c.offset
    voronoi = nodes.new("ShaderNodeTexVoronoi")
    voronoi.feature = "DISTANCE_TO_EDGE"
    voronoi.inputs["Scale"].default_value = c.scale
    falloff = nodes.new("ShaderNodeMath")
    falloff.operation = "MULTIPLY"
    falloff.inputs[1].default_value = -c.sharpness
    lines = nodes.new("ShaderNodeMath")
    lines.operation = "EXPONENT"
    gain = nodes.new("ShaderNodeMath")
    gain.operation, gain.inputs[1].default_value = "MULTIPLY_ADD", 2.0
    gain.inputs[2].default_value = 0.35  # dim light between the lines
    links.new(coords.outputs["Normal"], shift.inputs[0])
    links.new(shift.outputs["Vector"], voronoi.inputs["Vector"])
    links.new(voronoi.outputs["Distance"], falloff.inputs[0])
    links.new(falloff.outputs[0], lines.inputs[0])
    links.new(lines.outputs[0], gain.inputs[0])
    links.new(gain.outputs[0], emission.inputs["Strength"])
    obj = bpy.data.objects.new("opacify_caustics", light)
    obj.location = c.position  # spot lights shine along their local -Z: straight down
    scene.collection.objects.link(obj)
    return obj


def _add_image(tree, m: Material, dataset_dir: Path) -> None:
    """An image (the marker plate's ArUco grid) on object x/y coordinates, crisp (closest texel)."""
    nodes, links = tree.nodes, tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    x0, y0, x1, y1 = m.image.extent
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")  # POINT: (v * scale) rotated, + location
    mapping.inputs["Scale"].default_value = (1.0 / (x1 - x0), 1.0 / (y1 - y0), 1.0)
    mapping.inputs["Location"].default_value = (-x0 / (x1 - x0), -y0 / (y1 - y0), 0.0)
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(str(assets.asset_path(dataset_dir, m.image.path)), check_existing=True)
    tex.interpolation, tex.extension = "Closest", "EXTEND"
    links.new(coords.outputs["Object"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])


def _add_texture(tree, bsdf, m: Material) -> None:
    """Procedural table textures on object coordinates (no UVs needed)."""
    t, nodes, links = m.texture, tree.nodes, tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = (t.scale, t.scale, t.scale)
    links.new(coords.outputs["Object"], mapping.inputs["Vector"])
    if t.pattern == "plain":
        return
    if t.pattern == "checker":
        tex = nodes.new("ShaderNodeTexChecker")
        factor = tex.outputs["Fac"]
    elif t.pattern == "tiles":
        tex = nodes.new("ShaderNodeTexBrick")
        factor = tex.outputs["Fac"]
    elif t.pattern in ("wood", "marble"):
        tex = nodes.new("ShaderNodeTexWave")
        tex.wave_type = "RINGS" if t.pattern == "wood" else "BANDS"
        tex.inputs["Distortion"].default_value = t.distortion
        factor = tex.outputs["Fac"]
    else:
        tex = nodes.new("ShaderNodeTexNoise")
        tex.inputs["Distortion"].default_value = t.distortion
        factor = tex.outputs["Fac"]
    links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.inputs["A"].default_value = (*t.color_a, 1.0)
    mix.inputs["B"].default_value = (*t.color_b, 1.0)
    links.new(factor, mix.inputs["Factor"])
    links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])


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
