"""Shader-node graphs of the material library (description `Material.surface`): one small graph per
procedural family of assets/materials.yaml, all on object coordinates (no UVs), and user PBR sets
(image maps on a box-projected UV map that `add_box_uvs` gives the mesh).

Every family graph yields a pattern factor f in [0, 1]: Base Color = mix(color_a, color_b, f),
roughness varies a little with f, and f (or the family's own relief) drives a Bump node.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from generator import storage
from generator.scene.description import Material, Surface

UV_NAME = "opacify_box_uv"


class _Graph:
    """Node-building shorthands on one material's tree."""

    def __init__(self, tree, surface: Surface, anisotropy=(1.0, 1.0, 1.0)):
        self.nodes, self.links = tree.nodes, tree.links
        coords = self.nodes.new("ShaderNodeTexCoord")
        mapping = self.nodes.new("ShaderNodeMapping")
        mapping.inputs["Location"].default_value = surface.offset
        mapping.inputs["Scale"].default_value = [surface.scale * a for a in anisotropy]
        self.links.new(coords.outputs["Object"], mapping.inputs["Vector"])
        self.vector = mapping.outputs["Vector"]

    def tex(self, kind: str, vector=None, **settings):
        node = self.nodes.new(kind)
        for name, value in settings.items():
            if name in node.inputs:
                node.inputs[name].default_value = value
            else:
                setattr(node, name, value)
        self.links.new(vector if vector is not None else self.vector, node.inputs["Vector"])
        return node

    def math(self, operation: str, a, b=0.0, c=0.0):
        node = self.nodes.new("ShaderNodeMath")
        node.operation, node.use_clamp = operation, operation not in ("MULTIPLY_ADD",)
        for socket, value in zip(node.inputs, (a, b, c), strict=False):
            if isinstance(value, (int, float)):
                socket.default_value = value
            else:
                self.links.new(value, socket)
        return node.outputs["Value"]

    def scaled(self, factor: float, anisotropy):
        node = self.nodes.new("ShaderNodeVectorMath")
        node.operation = "MULTIPLY"
        node.inputs[1].default_value = [factor * a for a in anisotropy]
        self.links.new(self.vector, node.inputs[0])
        return node.outputs["Vector"]


def _wood(g: _Graph, s: Surface):
    rings = g.tex(
        "ShaderNodeTexWave",
        g.scaled(1.0, (0.15, 1.0, 1.0)),
        wave_type="RINGS",
        rings_direction="X",
        Scale=1.0,
        Distortion=s.detail,
        Detail=3.0,
        **{"Detail Scale": 1.5},
    )
    return g.math("POWER", rings.outputs["Fac"], 3.0), None


def _marble(g: _Graph, s: Surface):
    bands = g.tex(
        "ShaderNodeTexWave",
        wave_type="BANDS",
        Scale=1.0,
        Distortion=s.detail,
        Detail=8.0,
        **{"Detail Scale": 2.0, "Detail Roughness": 0.6},
    )
    return g.math("POWER", bands.outputs["Fac"], 8.0), None


def _grid(g: _Graph, s: Surface, brick_width: float, row_height: float, offset: float):
    """Brick node in units of one tile / brick: returns (mortar factor, colour output)."""
    brick = g.tex(
        "ShaderNodeTexBrick",
        offset=offset,
        Scale=1.0,
        **{
            "Mortar Size": s.detail,
            "Mortar Smooth": 0.1,
            "Brick Width": brick_width,
            "Row Height": row_height,
            "Bias": 0.0,
        },
    )
    brick.inputs["Color1"].default_value = (*s.color_a, 1.0)
    brick.inputs["Color2"].default_value = (*[0.85 * c for c in s.color_a], 1.0)
    brick.inputs["Mortar"].default_value = (*s.color_b, 1.0)
    return brick.outputs["Fac"], brick.outputs["Color"]


def _tiles(g: _Graph, s: Surface):
    return _grid(g, s, 1.0, 1.0, 0.0)


def _brick(g: _Graph, s: Surface):
    return _grid(g, s, 0.5, 0.25, 0.5)


def _fabric(g: _Graph, s: Surface):
    warp = g.tex("ShaderNodeTexWave", wave_type="BANDS", bands_direction="X", Scale=1.0, Distortion=s.detail)
    weft = g.tex("ShaderNodeTexWave", wave_type="BANDS", bands_direction="Y", Scale=1.0, Distortion=s.detail)
    fuzz = g.tex("ShaderNodeTexNoise", g.scaled(0.3, (1, 1, 1)), Scale=1.0, Detail=4.0)
    weave = g.math("MULTIPLY", warp.outputs["Fac"], weft.outputs["Fac"])
    return g.math("MULTIPLY_ADD", fuzz.outputs["Fac"], 0.4, g.math("MULTIPLY", weave, 0.8)), None


def _concrete(g: _Graph, s: Surface):
    mottle = g.tex("ShaderNodeTexNoise", Scale=1.0, Detail=s.detail, Roughness=0.65)
    pores = g.tex("ShaderNodeTexVoronoi", g.scaled(12.0, (1, 1, 1)), Scale=1.0)
    pits = g.math("LESS_THAN", pores.outputs["Distance"], 0.08)
    return g.math("MAXIMUM", g.math("MULTIPLY_ADD", mottle.outputs["Fac"], 1.6, -0.3), pits), None


def _plaster(g: _Graph, s: Surface):
    noise = g.tex("ShaderNodeTexNoise", Scale=1.0, Detail=s.detail, Roughness=0.5)
    return g.math("MULTIPLY", noise.outputs["Fac"], 0.35), None  # paint: a faint tint, a trowel relief


def _brushed_metal(g: _Graph, s: Surface):
    streaks = g.tex("ShaderNodeTexNoise", g.scaled(1.0, (1.0 / s.detail, 1.0, 1.0)), Scale=1.0, Detail=2.0)
    return g.math("MULTIPLY_ADD", streaks.outputs["Fac"], 2.0, -0.5), None


def _laminate(g: _Graph, s: Surface):
    speckle = g.tex("ShaderNodeTexNoise", Scale=1.0, Detail=1.0)
    return g.math("MULTIPLY", speckle.outputs["Fac"], s.detail), None


def _cardboard(g: _Graph, s: Surface):
    flutes = g.tex("ShaderNodeTexWave", g.scaled(0.1, (1, 1, 1)), wave_type="BANDS", bands_direction="X", Scale=1.0)
    fibres = g.tex(
        "ShaderNodeTexNoise", g.scaled(s.detail / max(s.scale, 1e-6), (4.0, 1.0, 1.0)), Scale=1.0, Detail=6.0
    )
    return g.math("MULTIPLY_ADD", flutes.outputs["Fac"], 0.3, g.math("MULTIPLY", fibres.outputs["Fac"], 0.7)), None


def _terrazzo(g: _Graph, s: Surface):
    chips = g.tex("ShaderNodeTexVoronoi", Scale=1.0, Randomness=1.0)
    return g.math("LESS_THAN", chips.outputs["Distance"], s.detail), None


def _granite(g: _Graph, s: Surface):
    grain = g.tex("ShaderNodeTexNoise", Scale=1.0, Detail=8.0, Roughness=0.7)
    mica = g.tex("ShaderNodeTexVoronoi", g.scaled(3.0, (1, 1, 1)), Scale=1.0)
    speckle = g.math("GREATER_THAN", grain.outputs["Fac"], 1.0 - s.detail)
    return g.math("MAXIMUM", speckle, g.math("LESS_THAN", mica.outputs["Distance"], 0.06)), None


FAMILY_GRAPHS = {
    "wood": _wood,
    "marble": _marble,
    "tiles": _tiles,
    "fabric": _fabric,
    "concrete": _concrete,
    "plaster": _plaster,
    "brushed_metal": _brushed_metal,
    "laminate": _laminate,
    "cardboard": _cardboard,
    "brick": _brick,
    "terrazzo": _terrazzo,
    "granite": _granite,
}


def add_surface(tree, m: Material, dataset_dir: Path) -> list:
    """The library graph of `m.surface` into the material's Principled BSDF. Returns its relief
    nodes (Bump, Normal Map): the label renders set their Strength to 0, since Cycles' Normal pass
    is the perturbed shading normal and the normal labels are the geometry's."""
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    if m.surface.family == "pbr":
        return _pbr(tree, bsdf, m.surface, dataset_dir)
    g = _Graph(tree, m.surface)
    factor, colour = FAMILY_GRAPHS[m.surface.family](g, m.surface)
    if colour is None:
        mix = g.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs["A"].default_value = (*m.surface.color_a, 1.0)
        mix.inputs["B"].default_value = (*m.surface.color_b, 1.0)
        g.links.new(factor, mix.inputs["Factor"])
        colour = mix.outputs["Result"]
    g.links.new(colour, bsdf.inputs["Base Color"])
    g.links.new(g.math("MULTIPLY_ADD", factor, 0.3 * m.roughness, 0.85 * m.roughness), bsdf.inputs["Roughness"])
    bump = g.nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = m.surface.bump
    bump.inputs["Distance"].default_value = 0.002
    g.links.new(factor, bump.inputs["Height"])
    g.links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    return [bump]


def _pbr(tree, bsdf, s: Surface, dataset_dir: Path) -> list:
    """Image maps of a user PBR set on the box UV map, repeated every 1 / scale metres."""
    nodes, links = tree.nodes, tree.links
    uv = nodes.new("ShaderNodeUVMap")
    uv.uv_map = UV_NAME
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = (s.scale, s.scale, 1.0)
    mapping.inputs["Location"].default_value = s.offset
    links.new(uv.outputs["UV"], mapping.inputs["Vector"])

    def image(kind: str, colour: bool):
        node = nodes.new("ShaderNodeTexImage")
        node.image = bpy.data.images.load(str(storage.asset_path(dataset_dir, s.maps[kind])), check_existing=True)
        if not colour:
            node.image.colorspace_settings.is_data = True
        links.new(mapping.outputs["Vector"], node.inputs["Vector"])
        return node.outputs["Color"]

    links.new(image("color", True), bsdf.inputs["Base Color"])
    links.new(image("roughness", False), bsdf.inputs["Roughness"])
    if "metalness" in s.maps:
        links.new(image("metalness", False), bsdf.inputs["Metallic"])
    normal_map = nodes.new("ShaderNodeNormalMap")
    normal_map.space, normal_map.uv_map = "TANGENT", UV_NAME
    colour = image("normal", False)
    if s.normal_convention == "dx":  # DirectX maps: green points down
        colour = _flip_green(nodes, links, colour)
    links.new(colour, normal_map.inputs["Color"])
    normal, reliefs = normal_map.outputs["Normal"], [normal_map]
    if "displacement" in s.maps:
        bump = nodes.new("ShaderNodeBump")
        bump.inputs["Strength"].default_value = 0.5 * s.bump
        bump.inputs["Distance"].default_value = 0.005 / max(s.scale, 1e-6)
        links.new(image("displacement", False), bump.inputs["Height"])
        links.new(normal, bump.inputs["Normal"])
        normal = bump.outputs["Normal"]
        reliefs.append(bump)
    links.new(normal, bsdf.inputs["Normal"])
    return reliefs


def _flip_green(nodes, links, colour):
    split, join = nodes.new("ShaderNodeSeparateColor"), nodes.new("ShaderNodeCombineColor")
    invert = nodes.new("ShaderNodeMath")
    invert.operation, invert.inputs[0].default_value = "SUBTRACT", 1.0
    links.new(colour, split.inputs["Color"])
    links.new(split.outputs["Green"], invert.inputs[1])
    links.new(split.outputs["Red"], join.inputs["Red"])
    links.new(invert.outputs["Value"], join.inputs["Green"])
    links.new(split.outputs["Blue"], join.inputs["Blue"])
    return join.outputs["Color"]


def add_box_uvs(mesh) -> None:
    """A UV map in metres by box projection (each face onto the plane its normal is closest to):
    what lets a tangent-space PBR normal map work on the project's UV-less meshes."""
    n_loops = len(mesh.loops)
    vertex_index = np.empty(n_loops, np.int32)
    mesh.loops.foreach_get("vertex_index", vertex_index)
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    normals = np.empty(len(mesh.polygons) * 3, np.float32)
    mesh.polygons.foreach_get("normal", normals)
    loop_total = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_total", loop_total)
    axis = np.repeat(np.abs(normals.reshape(-1, 3)).argmax(1), loop_total)
    points = co.reshape(-1, 3)[vertex_index]
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # the two coordinates in the projection plane
    uv = np.take_along_axis(points, keep, axis=1)
    layer = mesh.uv_layers.new(name=UV_NAME)
    layer.data.foreach_set("uv", uv.astype(np.float32).ravel())


def needs_uvs(materials: list[Material]) -> bool:
    return any(m.surface is not None and m.surface.family == "pbr" for m in materials)
