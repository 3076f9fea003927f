"""'Opacify this scene': the user's own open Blender scene -> its SceneDescription and RawRender.

Reads the scene (camera, meshes with modifiers applied, materials) into a SceneDescription and
renders the pair and the label passes. Non-destructive: rendering happens in a temporary scene that
links the user's collections; the metallic twin is swapped into material slots and every slot,
pass index and the temporary data are restored/removed afterwards, even on error. Writing the
sample into a dataset: generator.run.user_scene.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np
import trimesh

from generator.labels.masks import TRANSPARENT_PASS_INDEX
from generator.recipe import RenderSettings
from generator.render.base import RawRender
from generator.render.cycles import compat
from generator.render.cycles.passes import configure_passes, render_passes
from generator.scene.description import (
    Camera,
    EnvironmentMap,
    Material,
    RenderParams,
    SceneDescription,
    SceneObject,
    sample_key,
)
from generator.scene.objects.meshes import save_ply
from generator.scene.view.camera import from_blender_camera, intrinsics

TRANSPARENT_NODES = {"BSDF_GLASS", "BSDF_TRANSPARENT", "BSDF_REFRACTION"}


def is_transparent(material) -> bool:
    """Glass / Transparent / Refraction BSDF, Principled with transmission > 0, or mixes of them,
    reachable from the active material output's Surface socket."""
    tree = getattr(material, "node_tree", None)
    if material is None or tree is None:
        return False
    outputs = [n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.is_active_output] or [
        n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"
    ]
    seen, stack = set(), [link.from_node for o in outputs for link in o.inputs["Surface"].links]
    while stack:
        node = stack.pop()
        if node.name in seen:
            continue
        seen.add(node.name)
        if node.type in TRANSPARENT_NODES:
            return True
        if node.type == "BSDF_PRINCIPLED":
            socket = node.inputs["Transmission Weight"]
            if socket.default_value > 0 or socket.is_linked:
                return True
        stack += [link.from_node for socket in node.inputs for link in socket.links]
    return False


def _principled_params(material) -> dict:
    """Base colour / roughness / IOR / transmission of the material's Principled BSDF, if any."""
    tree = getattr(material, "node_tree", None)
    node = next((n for n in tree.nodes if n.type == "BSDF_PRINCIPLED"), None) if tree else None
    if node is None:
        return {}
    return {
        "base_color": list(node.inputs["Base Color"].default_value)[:3],
        "roughness": float(node.inputs["Roughness"].default_value),
        "ior": float(node.inputs["IOR"].default_value),
        "metallic": float(node.inputs["Metallic"].default_value),
        "transmission": float(node.inputs["Transmission Weight"].default_value),
    }


def _describe_material(material) -> Material:
    transparent = is_transparent(material)
    params = _principled_params(material)
    if transparent and not params.get("transmission"):
        params["transmission"] = 1.0
    return Material(
        name=material.name if material else "none", transparent=transparent, material_class="user", **params
    )


def _metal_twin(color, roughness):
    mat = bpy.data.materials.new("opacify_metal_twin")
    tree = compat.node_tree(mat)
    bsdf = tree.nodes.get("Principled BSDF") or tree.nodes.new("ShaderNodeBsdfPrincipled")
    compat.set_principled(bsdf, base_color=color, metallic=1.0, roughness=roughness, ior=1.5, transmission=0.0)
    return mat


def _link_scene(user_scene, name: str):
    """A scene showing the user's objects (linked, not copied), camera, world and resolution."""
    tmp = bpy.data.scenes.new(name)
    for child in user_scene.collection.children:
        tmp.collection.children.link(child)
    for obj in user_scene.collection.objects:
        tmp.collection.objects.link(obj)
    tmp.world, tmp.camera = user_scene.world, user_scene.camera
    for attr in ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y"):
        setattr(tmp.render, attr, getattr(user_scene.render, attr))
    tmp.render.engine = "CYCLES"
    return tmp


def _camera(scene) -> Camera:
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        raise ValueError(f"scene {scene.name!r} has no active camera")
    if scene.render.pixel_aspect_x != scene.render.pixel_aspect_y:
        raise ValueError("non-square pixels (pixel aspect) are not supported")
    if cam.data.type != "PERSP":
        raise ValueError(f"camera {cam.name!r} is {cam.data.type}; only perspective cameras are supported")
    r = scene.render
    w, h = r.resolution_x * r.resolution_percentage // 100, r.resolution_y * r.resolution_percentage // 100
    d = cam.data
    K = intrinsics(w, h, d.lens, d.sensor_width, d.sensor_height, d.sensor_fit, d.shift_x, d.shift_y)
    c2w = from_blender_camera(np.array(cam.matrix_world))
    return Camera(
        width=w,
        height=h,
        focal_mm=d.lens,
        sensor_width_mm=d.sensor_width,
        sensor_height_mm=d.sensor_height,
        sensor_fit=d.sensor_fit,
        shift_x=d.shift_x,
        shift_y=d.shift_y,
        K=K.tolist(),
        cam_to_world=c2w.tolist(),
        clip_start=d.clip_start,
        clip_end=d.clip_end,
    )


def _export_mesh(obj, depsgraph, root: Path) -> str:
    """The evaluated mesh (modifiers applied), triangulated, in the object frame, as a stored PLY."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
        v = np.empty(n_v * 3, np.float32)
        mesh.vertices.foreach_get("co", v)
        f = np.empty(n_t * 3, np.int32)
        mesh.loop_triangles.foreach_get("vertices", f)
        part = np.empty(n_t, np.int32)
        mesh.loop_triangles.foreach_get("material_index", part)
    finally:
        evaluated.to_mesh_clear()
    tm = trimesh.Trimesh(v.reshape(-1, 3), f.reshape(-1, 3), process=False)
    return "meshes/" + save_ply(tm, part.astype(np.uint8), root / "meshes")


def render_user_scene(
    user_scene,
    root: Path,
    index: int,
    *,
    metal_color=(0.8, 0.8, 0.8),
    metal_roughness=0.25,
    samples: int = 64,
    seed: int = 0,
) -> tuple[SceneDescription, RawRender]:
    """The open scene as sample `index` (scene and key): its description and its pair + label passes,
    rendered from its camera; the meshes are stored in the dataset at `root` (root/meshes)."""
    camera = _camera(user_scene)
    objects = [o for o in user_scene.objects if o.type == "MESH" and not o.hide_render]
    saved_obj = {o.name: o.pass_index for o in objects}
    slots = {o.name: [s.material for s in o.material_slots] for o in objects}
    materials = {m for mats in slots.values() for m in mats if m is not None}
    saved_mat = {m.name: m.pass_index for m in materials}
    tmp_dir = Path(tempfile.mkdtemp(prefix="opacify-user-"))
    tmp_scene = _link_scene(user_scene, "opacify_render_tmp")
    twin = _metal_twin(metal_color, metal_roughness)
    t0 = time.perf_counter()
    try:
        for i, obj in enumerate(objects, start=1):
            obj.pass_index = i
        for m in materials:
            m.pass_index = TRANSPARENT_PASS_INDEX if is_transparent(m) else 0
        tmp_scene.cycles.samples, tmp_scene.cycles.seed = samples, seed
        passes_path = configure_passes(tmp_scene, tmp_dir)
        passes = render_passes(tmp_scene, passes_path)
        t1 = time.perf_counter()
        for obj in objects:
            for slot, mat in zip(obj.material_slots, slots[obj.name], strict=True):
                if mat is not None and is_transparent(mat):
                    slot.material = twin
        opaque = render_passes(tmp_scene, passes_path)["Image"][..., :3]
        t2 = time.perf_counter()
        depsgraph = bpy.context.evaluated_depsgraph_get()  # the user's (active) scene: modifiers applied
        scene_objects = []
        for i, obj in enumerate(objects, start=1):
            mats = [_describe_material(m) for m in slots[obj.name]] or [Material(name="none", transparent=False)]
            scene_objects.append(
                SceneObject(
                    id=i,
                    name=obj.name,
                    category="user_scene",
                    transparent=any(m.transparent for m in mats),
                    mesh=_export_mesh(obj, depsgraph, root),
                    object_to_world=np.array(obj.matrix_world).tolist(),
                    parts=[m.name for m in mats],
                    materials=mats,
                    source={"blend": bpy.data.filepath},
                )
            )
    finally:
        for obj in objects:
            for slot, mat in zip(obj.material_slots, slots[obj.name], strict=True):
                slot.material = mat
            obj.pass_index = saved_obj[obj.name]
        for m in materials:
            m.pass_index = saved_mat[m.name]
        compat.remove_compositor(tmp_scene)
        bpy.data.scenes.remove(tmp_scene)
        bpy.data.materials.remove(twin)
        shutil.rmtree(tmp_dir, ignore_errors=True)

    desc = SceneDescription(
        key=sample_key(index, 0),
        index=index,
        scene_index=index,
        view_index=0,
        seed=seed,
        objects=scene_objects,
        camera=camera,
        environment=EnvironmentMap(
            source="scene",
            name=user_scene.world.name if user_scene.world else "none",
            path="",
            rotation_deg=0.0,
            strength=1.0,
        ),
        # the scene's own light paths and sharpness, the recipe defaults for the rest; not validated:
        # Blender's ranges are not the recipe's (0 bounces, more than 65536 samples)
        render=RenderParams.of(
            RenderSettings.model_construct(
                samples=samples,
                max_bounces=user_scene.cycles.max_bounces,
                transmission_bounces=user_scene.cycles.transmission_bounces,
                filter_width=user_scene.cycles.filter_width,
            ),
            seed=seed,
        ),
        opaque_target=Material(
            name="opaque_target",
            transparent=False,
            metallic=1.0,
            base_color=list(metal_color),
            roughness=metal_roughness,
            material_class="metal",
        ),
    )
    raw = RawRender(
        transparent=passes["Image"][..., :3],
        opaque=opaque,
        depth=passes["Depth.V"],
        normal_world=np.stack([passes[f"Normal.{c}"] for c in "XYZ"], -1),
        object_index=passes["IndexOB.V"],
        material_index=passes["IndexMA.V"],
        timings={"render_transparent_s": t1 - t0, "render_opaque_s": t2 - t1},
    )
    return desc, raw
