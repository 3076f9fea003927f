"""The WebDataset members of one sample: labels from the raw passes, encoded (PNG, EXR, meta.json).

Pure numpy/OpenCV: a `RawRender` (generator.render.base) and its scene description in, bytes out.
"""

from __future__ import annotations

import json
import time

import numpy as np

from generator.dataset.manifest import software_versions
from generator.dataset.members import member_names
from generator.image_codecs import encode_png, exr_bytes, to_half
from generator.imaging.develop import develop_pair
from generator.labels import inpaint
from generator.labels import masks as labels
from generator.labels import polarization as pol
from generator.labels import sensor_depth as sd
from generator.labels.per_object import per_object_outputs
from generator.labels.polarization import plane_distance
from generator.recipe import Recipe
from generator.scene.view.lens import camera_meta

CYCLES_MEMBERS = {
    "transparent.png",
    "opaque.png",
    "mask_obj.png",
    "mask_tr.png",
    "depth.exr",
    "normal.exr",
    "plane_distance.exr",
    "mask_content.png",
    "depth_content.exr",
    "depth_empty.exr",
}


def encode_sample(recipe: Recipe, desc, raw, timings: dict, renderer_info: dict, polar=None) -> dict[str, bytes]:
    """The WebDataset members of one sample (adds encode_s to `timings` before meta.json is written)."""
    t0 = time.perf_counter()
    lab = labels.make_labels(raw, desc.camera.cam_to_world)
    vessels = {o.id: o.inside for o in desc.objects if o.inside}
    lab["mask_content"] = labels.content_mask(
        raw.content_index, lab["mask_obj"], lab["mask_tr"], vessels, lab["depth"], raw.content_depth
    )
    visible = labels.visible_pixels(lab["mask_obj"], [o.id for o in desc.objects if not o.inside])
    visible |= labels.visible_pixels(lab["mask_content"], list(vessels))  # a content: seen through its vessel
    # develop what transparent.exr / opaque.exr store (half floats), so the PNGs are reproducible from them
    linear = {"transparent": to_half(raw.transparent), "opaque": None if raw.opaque is None else to_half(raw.opaque)}
    pair = develop_pair(linear["transparent"], linear["opaque"], recipe.camera, desc.seed, desc.index)
    images = {
        "transparent.png": lambda: encode_png(pair.transparent),
        "opaque.png": lambda: encode_png(pair.opaque),
        "mask_obj.png": lambda: encode_png(lab["mask_obj"]),
        "mask_tr.png": lambda: encode_png(lab["mask_tr"]),
        "mask_content.png": lambda: encode_png(lab["mask_content"]),
        "depth_content.exr": lambda: exr_bytes({"Z": labels.content_depth(raw.content_depth, lab["mask_content"])}),
        "depth_empty.exr": lambda: exr_bytes({"Z": lab["depth"] if raw.depth_empty is None else raw.depth_empty}),
        "depth.exr": lambda: exr_bytes({"Z": lab["depth"]}),
        "normal.exr": lambda: exr_bytes({c: lab["normal"][..., i] for i, c in enumerate("XYZ")}),
        "plane_distance.exr": lambda: plane_distance_member(desc, lab["depth"], lab["normal"]),
    }
    wanted = [m for m in member_names(recipe) if m in CYCLES_MEMBERS]
    members = {name: images[name]() for name in wanted} | linear_members(recipe, **linear)
    meta = sample_meta(desc, visible, timings, renderer_info, raw.samples_taken)
    meta.update(camera_meta(desc.camera))
    meta["imaging"] = pair.meta
    if desc.camera.framing is not None:
        meta["framing"] = desc.camera.framing.model_dump(mode="json")
    if desc.water is not None:
        meta["water"] = desc.water.model_dump(
            include={"name", "ior", "absorption", "scattering", "turbidity", "anisotropy"}
        ) | {"caustics": desc.water.caustics is not None}
    if desc.markers is not None:
        meta["markers"] = desc.markers
    if "per_object" in recipe.outputs:
        per_object_members, meta["per_object"] = per_object_outputs(raw)
        members.update(per_object_members)
    if "augmented" in recipe.outputs:
        members["augmented.png"], meta["augmented"] = augmented_member(recipe, desc, pair.transparent, lab)
    if "depth_raw" in recipe.outputs:
        members["depth_raw.png"], meta["depth_raw"] = raw_depth_member(recipe, desc, raw, lab)
    if polar is not None:
        polar_members, meta["polarization"] = stokes_members(recipe, polar)
        members.update(polar_members)
    timings["encode_s"] = time.perf_counter() - t0
    members["meta.json"] = json.dumps(meta, indent=1, allow_nan=False).encode()  # strict JSON: no NaN/Infinity
    return members


def linear_members(recipe: Recipe, transparent: np.ndarray, opaque: np.ndarray | None) -> dict[str, bytes]:
    """transparent.exr / opaque.exr: the linear renders as half floats, before exposure (docs/camera.md)."""
    if not recipe.render.linear_exr:
        return {}
    images = {"transparent": transparent, "opaque": opaque}
    return {
        f"{name}.exr": exr_bytes({"RGB": to_half(image)})
        for name, image in images.items()
        if image is not None and name in recipe.outputs
    }


def augmented_member(recipe: Recipe, desc, transparent8: np.ndarray, lab) -> tuple[bytes, dict]:
    """The transparent image with the marker plate inpainted away
    (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.4 Inpainting)."""
    a = recipe.augment
    remove, keep = inpaint.plate_and_objects(desc.objects)
    image = inpaint.augment(
        transparent8,
        lab["mask_obj"],
        remove,
        keep,
        inpaint.load_inpainter(a.inpainter, a.radius_px),
        a.grow_px,
        a.feather_px,
    )
    return encode_png(image), {"inpainter": a.inpainter, "removed_ids": remove, "kept_ids": keep}


def raw_depth_member(recipe: Recipe, desc, raw, lab) -> tuple[bytes, dict]:
    """Simulated raw sensor depth (uint16 mm, 0 = invalid) and its meta.json entry."""
    settings = recipe.sensor_depth
    if settings.model == "stereo":
        if raw.ir_pair is None:
            raise RuntimeError("sensor_depth.model 'stereo' needs the IR pair render")
        result = sd.stereo_raw_depth(*raw.ir_pair, desc.camera.K, settings, width=desc.camera.width)
        return encode_png(result), sd.sensor_meta(settings)
    result = sd.simulate(
        lab["depth"],
        raw.depth_behind,
        lab["mask_obj"],
        lab["mask_tr"],
        desc.objects,
        desc.camera.K,
        sd.sensor_rng(recipe.seed, desc.index),
        settings,
        raw.depth_exit,
    )
    return encode_png(result.raw_mm), sd.sensor_meta(settings, result, lab["mask_tr"])


def plane_distance_member(desc, depth, normal) -> bytes:
    """Eq. (7) of "Depth Estimation for Picking Transparent Objects Using a Polarization Camera":
    D(p) = depth(p) * (N(p) . K^-1 p~), so depth = D / (N . K^-1 p~)."""
    return exr_bytes({"D": plane_distance(depth, normal, desc.camera.K)})


def stokes_members(recipe: Recipe, polar) -> tuple[dict[str, bytes], dict]:
    """stokes/polarizers/dolp/aolp EXRs of a Mitsuba render, and its meta.json entry."""
    s = [polar.stokes[:, :, i] for i in range(4)]  # (H, W) mono or (H, W, 3) colour
    suffix = [""] if s[0].ndim == 2 else [".R", ".G", ".B"]

    def channels(prefix_arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for name, a in prefix_arrays.items():
            for i, sfx in enumerate(suffix):
                out[name + sfx] = a if a.ndim == 2 else a[..., i]
        return out

    polarizers = pol.polarizer_images(*s[:3])
    members = {
        "stokes.exr": exr_bytes(channels({f"S{i}": s[i] for i in range(4)})),
        "polarizers.exr": exr_bytes(channels(polarizers)),
        "dolp.exr": exr_bytes(channels({"DoLP": pol.dolp(*s[:3])})),
        "aolp.exr": exr_bytes(channels({"AoLP": pol.aolp(s[1], s[2])})),
    }
    if recipe.polarization.mosaic:
        members["pol_raw.exr"] = exr_bytes(channels({"raw": pol.mosaic(polarizers)}))
    meta = {
        "renderer": "mitsuba",
        "variant": polar.variant,
        "spectral": recipe.polarization.spectral,
        "samples": recipe.polarization.samples,
        "max_depth": recipe.polarization.max_depth,
        "aolp_convention": pol.AOLP_CONVENTION,
        "fallbacks": polar.fallbacks,
        "seconds": polar.seconds,
    }
    return members, meta


def sample_meta(desc, visible: dict[int, int], timings: dict, renderer_info: dict, samples_taken=None) -> dict:
    c = desc.camera
    objects = []
    for o in desc.objects:
        entry = o.model_dump(
            mode="json",
            include={
                "id",
                "name",
                "category",
                "transparent",
                "mesh",
                "object_to_world",
                "parts",
                "materials",
                "inside",
                "reaches_out",
            },
        )
        entry["material"] = entry["materials"][0]
        entry["visible_pixels"] = visible[o.id]
        entry["fully_occluded"] = visible[o.id] == 0
        objects.append(entry)
    return {
        "key": desc.key,
        "index": desc.index,
        "scene_index": desc.scene_index,
        "view_index": desc.view_index,
        "seed": desc.seed,
        "render_seed": desc.render.seed,
        "width": c.width,
        "height": c.height,
        "K": c.K,
        "cam_to_world": c.cam_to_world,
        "camera_convention": "OpenCV (x right, y down, z forward); world Z up; metres",
        "objects": objects,
        "environment": desc.environment.model_dump(mode="json"),
        "render": {
            **desc.render.model_dump(mode="json"),
            "quality": desc.render.settings.model_dump(mode="json"),
            **({"samples_taken": samples_taken} if samples_taken else {}),
            **renderer_info,
        },
        "versions": software_versions(),
        "timings": timings,
        "scene": desc.model_dump(mode="json"),
    }
