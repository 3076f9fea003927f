"""Blender materials and lights built from the scene description: Principled surfaces (with procedural
table textures, marker images and absorbing glass; library surfaces: surfaces.py), the invisible
material of the behind-the-glass depth, the water volume and the caustics spot light of an underwater
scene, and the area / spot lights of recipe `lights`.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from generator import storage
from generator.labels.masks import TRANSPARENT_PASS_INDEX
from generator.render.cycles import compat
from generator.scene.description import Light, Material, Water


def make_material(name: str, m: Material, outside_ior: float = 1.0):
    """A Principled material; `outside_ior` is the medium around the object (water): Cycles has no
    nested media, so the surface gets the relative index of refraction."""
    mat = bpy.data.materials.new(name)
    mat.pass_index = TRANSPARENT_PASS_INDEX if m.transparent else 0
    tree = compat.node_tree(mat)
    bsdf = tree.nodes.get("Principled BSDF") or tree.nodes.new("ShaderNodeBsdfPrincipled")
    compat.set_principled(
        bsdf,
        base_color=m.base_color,
        metallic=m.metallic,
        roughness=m.roughness,
        ior=max(m.ior / outside_ior, 1.01),
        transmission=m.transmission,
    )
    if m.texture is not None:
        _add_texture(tree, bsdf, m)
    if m.transparent and (m.absorption_density > 0 or m.scattering_density > 0):
        _add_volume(tree, m)
    return mat


def _add_volume(tree, m: Material) -> None:
    """Absorption tinted by the base colour, plus scattering in it (milk-like liquids)."""
    output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
    absorb = tree.nodes.new("ShaderNodeVolumeAbsorption")
    absorb.inputs["Color"].default_value = (*m.base_color, 1.0)
    absorb.inputs["Density"].default_value = m.absorption_density
    volume = absorb.outputs["Volume"]
    if m.scattering_density > 0:
        scatter = tree.nodes.new("ShaderNodeVolumeScatter")
        scatter.inputs["Color"].default_value = (*m.base_color, 1.0)
        scatter.inputs["Density"].default_value = m.scattering_density
        add = tree.nodes.new("ShaderNodeAddShader")
        tree.links.new(volume, add.inputs[0])
        tree.links.new(scatter.outputs["Volume"], add.inputs[1])
        volume = add.outputs["Shader"]
    tree.links.new(volume, output.inputs["Volume"])


def invisible_material():
    """A Transparent BSDF (alpha 0): Cycles' depth pass looks through it (the depth behind the glass)."""
    mat = bpy.data.materials.new("opacify_invisible")
    tree = compat.node_tree(mat)
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(tree.nodes.new("ShaderNodeBsdfTransparent").outputs["BSDF"], out.inputs["Surface"])
    return mat


def peel_material():
    """Depth peeling: see-through (Transparent BSDF, which Cycles' depth pass skips) until the camera
    ray has passed `peel_layers` transparent surfaces, then opaque: the depth pass records the next
    surface. Set the layer with :func:`set_peel_layer`; its pass index marks hits as transparent."""
    mat = bpy.data.materials.new("opacify_peel")
    mat.pass_index = TRANSPARENT_PASS_INDEX
    tree = compat.node_tree(mat)
    tree.nodes.clear()
    path = tree.nodes.new("ShaderNodeLightPath")
    passed = tree.nodes.new("ShaderNodeMath")
    passed.name, passed.operation = "peel_layers", "GREATER_THAN"
    mix = tree.nodes.new("ShaderNodeMixShader")
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(path.outputs["Transparent Depth"], passed.inputs[0])
    tree.links.new(passed.outputs["Value"], mix.inputs["Fac"])
    tree.links.new(tree.nodes.new("ShaderNodeBsdfTransparent").outputs["BSDF"], mix.inputs[1])
    tree.links.new(tree.nodes.new("ShaderNodeBsdfDiffuse").outputs["BSDF"], mix.inputs[2])
    tree.links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


def set_peel_layer(mat, layers: int) -> None:
    """Make `peel_material` opaque from its (layers + 1)-th surface on (0 = the first surface)."""
    compat.node_tree(mat).nodes["peel_layers"].inputs[1].default_value = layers - 0.5


def water_scene(scene, water: Water) -> tuple[list, list]:
    """The water box (volume shader only: Cycles passes rays and label passes through its boundary,
    and finds the camera inside it) and the caustics spot light, linked into `scene`: (objects, materials)."""
    lo, hi = np.array(water.box_min), np.array(water.box_max)
    corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    mesh = bpy.data.meshes.new("opacify_water")
    mesh.from_pydata(corners.tolist(), [], quads)
    mat = bpy.data.materials.new("opacify_water")
    water_volume(compat.node_tree(mat), water)
    mesh.materials.append(mat)
    obj = bpy.data.objects.new("opacify_water", mesh)
    scene.collection.objects.link(obj)
    objects = [obj]
    if water.caustics is not None:
        objects.append(caustics_light(scene, water.caustics))
    return objects, [mat]


def water_volume(tree, water: Water) -> None:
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


def caustics_light(scene, c) -> object:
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


def scene_lights(scene, lights: list[Light]) -> list:
    """The description's area and spot lights, linked into `scene`, each aimed at its target
    (Blender lights shine along their local -Z)."""
    objects = []
    for k, light in enumerate(lights):
        data = bpy.data.lights.new(f"opacify_light_{k}", light.kind.upper())
        data.energy, data.color = light.power_w, light.color
        if light.kind == "area":
            data.shape, data.size = "SQUARE", light.size
        else:
            data.spot_size, data.spot_blend, data.shadow_soft_size = math.radians(light.spot_angle_deg), 0.2, light.size
        obj = bpy.data.objects.new(f"opacify_light_{k}", data)
        obj.location = light.position
        direction = Vector(light.target) - Vector(light.position)
        obj.rotation_mode = "QUATERNION"
        obj.rotation_quaternion = direction.to_track_quat("-Z", "Y")
        scene.collection.objects.link(obj)
        objects.append(obj)
    return objects


def add_image(tree, m: Material, dataset_dir: Path) -> None:
    """An image (the marker plate's ArUco grid) on object x/y coordinates, crisp (closest texel)."""
    nodes, links = tree.nodes, tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    x0, y0, x1, y1 = m.image.extent
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")  # POINT: (v * scale) rotated, + location
    mapping.inputs["Scale"].default_value = (1.0 / (x1 - x0), 1.0 / (y1 - y0), 1.0)
    mapping.inputs["Location"].default_value = (-x0 / (x1 - x0), -y0 / (y1 - y0), 0.0)
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(str(storage.asset_path(dataset_dir, m.image.path)), check_existing=True)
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
