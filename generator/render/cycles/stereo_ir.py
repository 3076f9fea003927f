"""Active-stereo IR pair in Cycles (physically based raw depth, in the spirit of DREDS).

:func:`render_ir_pair` renders (for :meth:`CyclesRenderer.render`, when asked for the IR_PAIR
capability), inside an already built scene, the left and the right infrared image of a rectified
stereo pair lit by a dot-pattern projector. The images go through the same transparent and
specular materials as the RGB pair, so on glass the pattern is refracted, reflected or missing and
semi-global matching (:func:`generator.labels.sensor_depth.stereo_raw_depth`) fails there the way
real active-stereo sensors fail.

Design
------
* **Cameras.** Left IR camera = the RGB camera (raw depth is pixel-aligned with the RGB image);
  right IR camera = :func:`sensor_depth.right_camera` (``+baseline`` along the camera x axis, same
  orientation and K: a rectified pair, disparity ``fx·B/z``). The right camera is a temporary
  object sharing the RGB camera's data block, so its K is identical by construction.
* **Projector.** A Cycles spot light (point source: radius 0, no blend) placed like on a RealSense
  D4xx: on the baseline, between the two IR cameras (``projector_offset`` = 0.5 of the baseline
  from the left camera by default), looking along the optical axis. Its emission is modulated by
  :func:`sensor_depth.dot_pattern` through the light's node tree: Texture Coordinate *Normal*
  (the emission direction in light space, the spot shines along its local -Z) → perspective divide
  ``(x/-z, y/-z)`` → Mapping (``tan`` of the half cone → ``[0, 1]``) → Image Texture (clip
  extension, non-colour data) → Emission *Strength*. The cone covers the whole camera frustum
  seen from the projector (image corners plus the parallax of the projector offset at the
  profile's minimum depth, plus a margin). The pattern is a fixed property of the simulated device:
  drawn from ``rng_for(desc.seed, Stream.PATTERN)`` (the same for every sample of a dataset).
* **Ambient.** An IR-pass filter sees little of the visible HDR: the world is swapped for a
  uniform sky (:func:`ambient_radiance`: ``stereo.ambient`` times a dot's irradiance at 1 m),
  invisible to camera rays; other lights are scaled by ``ambient``. The HDR's sun and softboxes
  would only add Monte-Carlo noise that drowns the dots.
* **Wider on the left.** Both views are rendered :func:`sensor_depth.ir_margin` columns wider on
  the left (same fx, the principal point moved), so SGBM's unmatched band falls outside the RGB
  frame, as a RealSense's wider depth imagers do.
* **Sampling.** ``settings.stereo.samples`` Cycles samples, no denoising, a seed per view
  (:func:`ir_seed`: independent noise, like two imagers). Bounces, caustics and materials stay the
  sample's.
* **Output.** Grayscale = mean of the linear RGB of the ``Image`` pass, float32 H x (W + margin).

Everything added (light, pattern image, right camera, IR world) is removed and every changed setting
restored in a ``finally``, so a normal :meth:`CyclesRenderer.render` afterwards is unaffected.
Blender 4.5 / 5.0 differences: only :func:`_light_node_tree` (light ``use_nodes``).
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import bpy
import numpy as np

from generator.labels import sensor_depth
from generator.render.cycles import compat
from generator.render.cycles.geometry import blender_matrix
from generator.render.cycles.passes import render_passes
from generator.rng import Stream, rng_for
from generator.scene.view.camera import to_blender_camera

AMBIENT_FRACTION = 0.05  # IR ambient to a dot at 1 m, when the settings carry no stereo.ambient
CONE_MARGIN = 1.05  # extra tangent of the projector's half cone beyond the camera frustum
_PREFIX = "opacify_ir_"


def _stereo_settings(settings):
    """Accept a SensorDepth (with .stereo) or a bare StereoSettings."""
    return settings.stereo if hasattr(settings, "stereo") else settings


def baseline_of(settings) -> float:
    """The stereo baseline of SensorDepth settings: stereo.baseline_m, else the profile's, else 50 mm."""
    s = _stereo_settings(settings)
    profile = getattr(settings, "sensor", None)
    return float(s.baseline_m or (profile.baseline_m if profile is not None else 0.0) or 0.050)


@lru_cache(maxsize=4)
def _pattern(size: int, density: float, dot_px: float, seed: int) -> np.ndarray:
    rng = rng_for(seed, Stream.PATTERN)
    return sensor_depth.dot_pattern(size, size, rng, density=density, dot_px=dot_px)


def projector_pattern(desc, settings) -> np.ndarray:
    """float32 NxN dot pattern of the projector (fixed per dataset seed); N = pattern_size, or
    matched to the camera's resolution when that is unset."""
    s = _stereo_settings(settings)
    size = s.pattern_size or matched_pattern_size(desc.camera, settings)
    return _pattern(int(size), float(s.pattern_density), float(s.pattern_dot_px), int(desc.seed))


def projector_half_tangent(K, width: int, height: int, offset_m: float, min_depth_m: float) -> float:
    """tan of the half angle of a cone (apex offset_m along camera x) covering the camera frustum
    for every depth >= min_depth_m."""
    K = np.asarray(K, float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tx = max(abs(-0.5 - cx), abs(width - 0.5 - cx)) / fx + abs(offset_m) / max(min_depth_m, 1e-3)
    ty = max(abs(-0.5 - cy), abs(height - 0.5 - cy)) / fy
    return float(math.hypot(tx, ty) * CONE_MARGIN)


def matched_pattern_size(camera, settings=None, projector_offset: float = 0.5) -> int:
    """Pattern side giving about one projector pixel per camera pixel for `camera` (a scene Camera).

    The default ``pattern_size`` (1024) suits ~640x480; at tiny test sizes the dots of a 1024 pattern
    are ~8x smaller than a pixel and average out (SGBM then finds almost nothing).
    """
    baseline = baseline_of(settings) if settings is not None else 0.050
    profile = getattr(settings, "sensor", None)
    min_depth = profile.min_depth_m if profile is not None and profile.min_depth_m > 0 else 0.2
    t = projector_half_tangent(camera.K, camera.width, camera.height, projector_offset * baseline, min_depth)
    return int(min(max(math.ceil(2 * t * camera.K[0][0] / 8) * 8, 64), 8192))


def ir_seed(render_seed: int, eye: int) -> int:
    """Cycles seed of the left (eye 0) and right (1) IR render: distinct, so their sampling noise is
    independent like two real imagers'. One seed for both puts the same noise at the same pixel of
    either image, a false match at disparity 0 that the matcher's uniqueness test turns into holes."""
    return (int(render_seed) * 2 + 1 + eye) % (1 << 31)


def _light_node_tree(light):
    """A light's shader node tree (4.5 needs use_nodes; 5.0 deprecates it but still honours it)."""
    if getattr(light, "node_tree", None) is None or not compat.IS_5:
        light.use_nodes = True
    return light.node_tree


def _pattern_image(pattern: np.ndarray):
    n = pattern.shape[0]
    image = bpy.data.images.new(_PREFIX + "pattern", n, pattern.shape[1], alpha=False, float_buffer=True)
    image.colorspace_settings.name = "Non-Color"
    rgba = np.empty(pattern.shape + (4,), np.float32)
    rgba[..., :3] = pattern[::-1, :, None]  # Blender rows are bottom-up: image row 0 = pattern's last row
    rgba[..., 3] = 1.0
    image.pixels.foreach_set(rgba.ravel())
    image.update()  # a generated image: Cycles reads its pixels from memory, nothing is written to disk
    return image


def _make_projector(scene, image, half_tangent: float, power_w: float):
    light = bpy.data.lights.new(_PREFIX + "projector", "SPOT")
    light.energy = power_w
    light.spot_size = min(2.0 * math.atan(half_tangent), math.radians(179.0))
    light.spot_blend = 0.0
    light.shadow_soft_size = 0.0  # a point source: sharp dots and shadows
    if hasattr(light, "use_soft_falloff"):  # 4.0+: else the spot fades towards grazing angles
        light.use_soft_falloff = False
    tree = _light_node_tree(light)
    nodes, links = tree.nodes, tree.links
    nodes.clear()
    coords = nodes.new("ShaderNodeTexCoord")
    sep = nodes.new("ShaderNodeSeparateXYZ")
    neg_z = nodes.new("ShaderNodeMath")
    neg_z.operation = "MULTIPLY"
    neg_z.inputs[1].default_value = -1.0
    div_x, div_y = nodes.new("ShaderNodeMath"), nodes.new("ShaderNodeMath")
    comb = nodes.new("ShaderNodeCombineXYZ")
    mapping = nodes.new("ShaderNodeMapping")
    tex = nodes.new("ShaderNodeTexImage")
    emission = nodes.new("ShaderNodeEmission")
    out = nodes.new("ShaderNodeOutputLight")
    links.new(coords.outputs["Normal"], sep.inputs["Vector"])
    links.new(sep.outputs["Z"], neg_z.inputs[0])
    for div, axis in ((div_x, "X"), (div_y, "Y")):
        div.operation = "DIVIDE"
        links.new(sep.outputs[axis], div.inputs[0])
        links.new(neg_z.outputs["Value"], div.inputs[1])
        links.new(div.outputs["Value"], comb.inputs[axis])
    # (x/-z, y/-z) in [-t, t] -> [0, 1]: v * 1/(2t) + 0.5
    scale = 1.0 / (2.0 * half_tangent)
    mapping.inputs["Scale"].default_value = (scale, scale, 1.0)
    mapping.inputs["Location"].default_value = (0.5, 0.5, 0.0)
    links.new(comb.outputs["Vector"], mapping.inputs["Vector"])
    tex.image = image
    tex.extension = "CLIP"
    tex.interpolation = "Linear"
    links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    emission.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    links.new(tex.outputs["Color"], emission.inputs["Strength"])
    links.new(emission.outputs["Emission"], out.inputs["Surface"])
    obj = bpy.data.objects.new(_PREFIX + "projector", light)
    scene.collection.objects.link(obj)
    return obj


def ambient_radiance(ambient: float, projector_w: float) -> float:
    """Radiance of the uniform IR ambient world: `ambient` times a dot's irradiance at 1 m, so that
    ``ambient`` reads as "ambient-to-projector ratio at 1 m" whatever the scene's HDR. (A point spot
    light of P watts gives P / 4π W/m² at 1 m; a uniform sky of radiance L gives π·L.)"""
    return float(ambient) * float(projector_w) / (4.0 * math.pi) / math.pi


def _ir_world(scene, radiance: float, undo: list) -> None:
    """Swap in a uniform grey world (an IR-pass filter sees little of the visible HDR: no sun, no
    softboxes, whose small bright sources only add Monte-Carlo noise at the IR sample count)."""
    world = bpy.data.worlds.new(_PREFIX + "world")
    world.use_nodes = True
    background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    background.inputs["Strength"].default_value = radiance
    world.cycles_visibility.camera = False  # seen directly, the sky reflects no projector light: no return
    undo.append((scene, "world", scene.world))
    scene.world = world


def _widen_camera(scene, K, width: int, height: int, margin: int, undo: list) -> np.ndarray:
    """Render `margin` more columns on the left with the same focal length and rows (horizontal
    sensor fit, sensor width and shift solved from K); returns the widened K."""
    data, render = scene.camera.data, scene.render
    for target, names in (
        (data, ("sensor_fit", "sensor_width", "shift_x", "shift_y")),
        (render, ("resolution_x", "resolution_y")),
    ):
        undo.extend((target, name, getattr(target, name)) for name in names)
    wide = width + margin
    K = np.asarray(K, float)
    fx, cx, cy = K[0, 0], K[0, 2] + margin, K[1, 2]
    data.sensor_fit, data.sensor_width = "HORIZONTAL", data.lens * wide / fx
    data.shift_x, data.shift_y = (wide / 2.0 - 0.5 - cx) / wide, (cy + 0.5 - height / 2.0) / wide
    render.resolution_x, render.resolution_y = wide, height
    out = K.copy()
    out[0, 2] = cx
    return out


def _dim_lights(scene, ambient: float, undo: list) -> None:
    """Scale every light of the scene by `ambient`, appending undo records."""
    for obj in scene.objects:
        if obj.type == "LIGHT":
            undo.append((obj.data, "energy", obj.data.energy))
            obj.data.energy = obj.data.energy * ambient


def render_ir_pair(
    renderer,
    desc,
    settings,
    *,
    ambient: float | None = None,
    projector_offset: float = 0.5,
    timings: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right linear IR images (float32 H x (W + margin)) of `desc`'s active-stereo pair,
    rendered :func:`sensor_depth.ir_margin` columns wider on the left than the RGB image (its
    rightmost W columns are the RGB camera's pixels; ``stereo_raw_depth(..., width=W)`` crops).

    renderer          a CyclesRenderer (``desc`` is built first; the build is cached per scene)
    desc              the sample's SceneDescription; the left IR camera is ``desc.camera``
    settings          ``recipe.SensorDepth`` (its ``stereo`` and profile) or a StereoSettings
    ambient           world / other-light strength factor during the IR renders (default: the
                      settings' ``stereo.ambient``)
    projector_offset  projector position on the baseline, as a fraction of it from the left camera
                      (0 = at the left camera, 0.5 = between the cameras like a RealSense D4xx)
    timings           optional dict receiving ``ir_left_s`` / ``ir_right_s``
    """
    renderer.build(desc)
    scene, s = renderer.scene, _stereo_settings(settings)
    ambient = getattr(s, "ambient", AMBIENT_FRACTION) if ambient is None else ambient
    profile = getattr(settings, "sensor", None)
    cam = desc.camera
    c2w = np.asarray(cam.cam_to_world, float)
    baseline = baseline_of(settings)
    offset = projector_offset * baseline
    min_depth = profile.min_depth_m if profile is not None and profile.min_depth_m > 0 else 0.2
    max_depth = profile.max_depth_m if profile is not None else 10.0
    margin = sensor_depth.ir_margin(cam.K[0][0], baseline, min_depth, max_depth)
    cy, left_camera = scene.cycles, scene.camera
    saved = [(cy, name, getattr(cy, name)) for name in ("samples", "seed", "use_denoising")]
    saved += [(scene, "camera", scene.camera)]
    added_objects, image, light_data, right = [], None, None, None
    try:
        _dim_lights(scene, ambient, saved)
        _ir_world(scene, ambient_radiance(ambient, s.projector_strength), saved)
        wide_K = _widen_camera(scene, cam.K, cam.width, cam.height, margin, saved)
        half_t = projector_half_tangent(wide_K, cam.width + margin, cam.height, offset, min_depth)
        image = _pattern_image(projector_pattern(desc, settings))
        projector = _make_projector(scene, image, half_t, float(s.projector_strength))
        light_data = projector.data
        added_objects.append(projector)
        projector.matrix_world = blender_matrix(to_blender_camera(sensor_depth.right_camera(c2w, offset)))
        right = bpy.data.objects.new(_PREFIX + "right_camera", scene.camera.data)
        scene.collection.objects.link(right)
        added_objects.append(right)
        right.matrix_world = blender_matrix(to_blender_camera(sensor_depth.right_camera(c2w, baseline)))
        cy.samples, cy.use_denoising = int(s.samples), False
        images = []
        for eye, (name, camera) in enumerate((("ir_left_s", left_camera), ("ir_right_s", right))):
            t0 = time.perf_counter()
            scene.camera = camera
            cy.seed = ir_seed(desc.render.seed, eye)
            images.append(render_passes(scene, renderer.passes_path)["Image"][..., :3].mean(axis=-1))
            if timings is not None:
                timings[name] = time.perf_counter() - t0
        left_ir, right_ir = (np.ascontiguousarray(np.nan_to_num(x), dtype=np.float32) for x in images)
        return left_ir, right_ir
    finally:
        for obj in added_objects:
            bpy.data.objects.remove(obj, do_unlink=True)
        if light_data is not None:
            bpy.data.lights.remove(light_data, do_unlink=True)
        if image is not None:
            bpy.data.images.remove(image, do_unlink=True)
        for target, name, value in reversed(saved):
            setattr(target, name, value)
        for world in [w for w in bpy.data.worlds if w.name.startswith(_PREFIX)]:
            bpy.data.worlds.remove(world, do_unlink=True)
        compat.forget_light_sampling(scene)
