"""SceneDescription -> Mitsuba 3 scene dict (pure: no mitsuba import, snapshot-testable).

What each Blender (Principled) material becomes, the documented mapping:

| scene material                         | Mitsuba BSDF                                                        |
| -------------------------------------- | ------------------------------------------------------------------- |
| transparent (transmission = 1)         | `dielectric` (roughness < 0.01) / `roughdielectric` (GGX alpha = roughness^2), same IOR, tint as `specular_transmittance` |
| transparent (0 < transmission < 1)     | `blendbsdf` of the above and `pplastic` (weight = transmission)      |
| metallic = 1 (the opaque twin, metal distractors) | `conductor` / `roughconductor`, aluminium, tinted by `specular_reflectance` |
| everything else (caps, labels, painted distractors, table) | `pplastic` (polarization-aware plastic), `diffuse_reflectance` = base colour |
| 0 < metallic < 1                       | `blendbsdf` of pplastic and conductor (weight = metallic)            |
| procedural table texture               | fallback: its mean colour (recorded in meta.json `polarization.fallbacks`) |
| library surface (`surface`: a family or a user PBR set) | fallback: its mean colour (the family's colours, the PBR colour map's mean), recorded the same way |

Recipe `lights`: an area light is a `rectangle` with an `area` emitter of radiance P / (pi A); a
spot light a `spot` emitter of intensity P / (4 pi) with the half cone angle (Blender's watts, as
Cycles reads them for a point light and a one-sided area light).

Blender's `plastic`/`diffuse` would give DoLP exactly 0 for glossy plastic, hence `pplastic`.
Volume absorption (absorption_density > 0) is approximated by the tint (recorded as a fallback).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from generator.scene.description import Camera, EnvironmentMap, Light, Material, SceneDescription
from generator.scene.view.camera import opencv_to_mitsuba

SMOOTH = 0.01  # below this roughness a surface is treated as perfectly smooth


class MappingError(ValueError):
    """A material or camera the Mitsuba adapter cannot represent; names the object and material."""


def _alpha(roughness: float) -> float:
    return max(roughness * roughness, 1e-4)


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in c]}


def _plastic(m: Material) -> dict:
    return {
        "type": "pplastic",
        "diffuse_reflectance": _rgb(m.base_color),
        "alpha": _alpha(m.roughness),
        "int_ior": float(m.ior),
    }


def _conductor(m: Material) -> dict:
    base = {"material": "Al", "specular_reflectance": _rgb(m.base_color)}
    if m.roughness < SMOOTH:
        return {"type": "conductor", **base}
    return {"type": "roughconductor", "distribution": "ggx", "alpha": _alpha(m.roughness), **base}


def _dielectric(m: Material) -> dict:
    base = {"int_ior": float(m.ior), "ext_ior": 1.0, "specular_transmittance": _rgb(m.base_color)}
    if m.roughness < SMOOTH:
        return {"type": "dielectric", **base}
    return {"type": "roughdielectric", "distribution": "ggx", "alpha": _alpha(m.roughness), **base}


def bsdf_for(m: Material, owner: str) -> tuple[dict, list[str]]:
    """(BSDF dict, fallback notes) of one material; MappingError when it has no mapping."""
    notes = []
    for name in ("ior", "roughness", "metallic", "transmission"):
        value = getattr(m, name)
        if not math.isfinite(value):
            raise MappingError(f"{owner} material {m.name!r}: {name} = {value} cannot be mapped to Mitsuba")
    if m.surface is not None:  # sampling set base_color to the surface's mean colour
        what = "user PBR set" if m.surface.family == "pbr" else f"library family {m.surface.family!r}"
        notes.append(f"{owner} material {m.name!r}: {what} -> its mean colour")
    if m.texture is not None and m.texture.pattern != "plain":
        mean = (np.add(m.texture.color_a, m.texture.color_b) / 2).tolist()
        m = m.model_copy(update={"base_color": mean})
        notes.append(f"{owner} material {m.name!r}: procedural texture {m.texture.pattern!r} -> its mean colour")
    if m.transparent:
        if m.absorption_density > 0:
            notes.append(f"{owner} material {m.name!r}: volume absorption -> transmittance tint")
        if m.scattering_density > 0:
            notes.append(f"{owner} material {m.name!r}: volume scattering -> left out (clear dielectric)")
        glass = _dielectric(m)
        if m.transmission >= 0.999:
            return glass, notes
        return {"type": "blendbsdf", "weight": float(m.transmission), "bsdf_0": _plastic(m), "bsdf_1": glass}, notes
    if m.metallic >= 0.999:
        return _conductor(m), notes
    if m.metallic <= 0.001:
        return _plastic(m), notes
    return {"type": "blendbsdf", "weight": float(m.metallic), "bsdf_0": _plastic(m), "bsdf_1": _conductor(m)}, notes


def sensor_dict(camera: Camera, spp: int, seed: int, transform: Callable = lambda m: m) -> dict:
    """A perspective sensor with exactly the camera's K and pose."""
    K = np.asarray(camera.K)
    w, h = camera.width, camera.height
    if (
        abs(K[0, 0] - K[1, 1]) > 1e-9 * K[0, 0]
        or abs(K[0, 2] - (w / 2 - 0.5)) > 1e-6
        or abs(K[1, 2] - (h / 2 - 0.5)) > 1e-6
    ):
        raise MappingError(
            "Mitsuba adapter: only square pixels with a centred principal point (no lens shift) are supported"
        )
    fov_x = math.degrees(2 * math.atan(w / (2 * K[0, 0])))
    return {
        "type": "perspective",
        "fov": fov_x,
        "fov_axis": "x",
        "near_clip": camera.clip_start,
        "far_clip": camera.clip_end,
        "to_world": transform(opencv_to_mitsuba(np.asarray(camera.cam_to_world)).tolist()),
        "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }


def environment_to_world(rotation_deg: float) -> np.ndarray:
    """Mitsuba envmap to_world reproducing Blender's equirectangular lookup rotated about world Z.

    Cycles looks up direction Rz(theta) d with u = 1/2 - atan2(y, x) / 2pi and v from z (up);
    Mitsuba looks up l = to_world^-1 d with u = atan2(l.x, -l.z) / 2pi and v from l.y (up).
    Matching them gives l = (y, z, x) before the rotation.
    """
    blender_to_local = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])
    t = math.radians(rotation_deg)
    rz = np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = np.linalg.inv(blender_to_local @ rz)
    return m


def environment_dict(env: EnvironmentMap, path: str, transform: Callable = lambda m: m) -> dict:
    return {
        "type": "envmap",
        "filename": path,
        "scale": float(env.strength),
        "to_world": transform(environment_to_world(env.rotation_deg).tolist()),
    }


def _aimed(light: Light, half_size: float = 1.0) -> list[list[float]]:
    """to_world of an emitter at the light's position whose local +Z points at its target (the
    rectangle's local [-1, 1]^2 scaled to the light's side)."""
    origin, target = np.asarray(light.position, float), np.asarray(light.target, float)
    z = (target - origin) / np.linalg.norm(target - origin)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x * half_size, np.cross(z, x) * half_size, z, origin
    return m.tolist()


def light_dict(light: Light, transform: Callable = lambda m: m) -> dict:
    colour = np.asarray(light.color, float)
    if light.kind == "area":
        radiance = colour * light.power_w / (math.pi * light.size**2)
        return {
            "type": "rectangle",
            "to_world": transform(_aimed(light, light.size / 2)),
            "emitter": {"type": "area", "radiance": _rgb(radiance)},
        }
    cutoff = light.spot_angle_deg / 2
    return {
        "type": "spot",
        "to_world": transform(_aimed(light)),
        "intensity": _rgb(colour * light.power_w / (4 * math.pi)),
        "cutoff_angle": cutoff,
        "beam_width": cutoff * 0.8,  # Blender's spot_blend 0.2
    }


def scene_dict(
    desc: SceneDescription,
    part_mesh: Callable[[str, int], str],
    environment_path: str,
    *,
    spp: int,
    max_depth: int,
    transform: Callable = lambda m: m,
) -> tuple[dict, list[str]]:
    """(Mitsuba scene dict, fallback notes). `part_mesh(mesh, part)` gives a PLY of one part's
    faces (None if it has none)."""
    scene = {
        "type": "scene",
        "integrator": {
            "type": "stokes",
            "integrator": {
                "type": "aov",
                "aovs": "dd:depth,nn:sh_normal",
                "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": False},
            },
        },
        "sensor": sensor_dict(desc.camera, spp, desc.render.seed, transform),
        "environment": environment_dict(desc.environment, environment_path, transform),
    }
    for k, light in enumerate(desc.lights):
        scene[f"light_{k}"] = light_dict(light, transform)
    notes: list[str] = []
    for obj in desc.objects:
        for part, material in enumerate(obj.materials):
            filename = part_mesh(obj.mesh, part)
            if filename is None:  # a part whose faces were all re-tagged by a later decoration
                continue
            bsdf, more = bsdf_for(material, obj.name)
            notes += more
            scene[f"{obj.name}_part{part}"] = {
                "type": "ply",
                "filename": filename,
                "face_normals": False,
                "to_world": transform(obj.object_to_world),
                "bsdf": bsdf,
            }
    return scene, notes
