"""From the linear pair to the 8-bit pair, as a camera would: meter, expose, sensor, tone curve, JPEG.

One exposure (metered on the transparent image) and one draw of every sensor effect serve both images
of the pair, so their ratio of exposures is exactly 1 and every label stays pixel-aligned. The steps and
their order are docs/camera.md; meta.json["imaging"] records every number drawn or metered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.imaging import exposure, sensor, tone
from generator.recipe import CameraSettings
from generator.rng import Stream, rng_for


@dataclass
class DevelopedPair:
    transparent: np.ndarray  # (H, W, 3) uint8
    opaque: np.ndarray | None  # (H, W, 3) uint8
    meta: dict  # meta.json["imaging"]


def develop_pair(transparent: np.ndarray, opaque: np.ndarray | None, camera: CameraSettings, seed: int, index: int):
    """The 8-bit images of sample `index` from its linear renders (float (H, W, 3), scene-referred;
    `opaque` None when the recipe has no opaque image)."""
    rng = rng_for(seed, index, Stream.IMAGING)
    offset = float(rng.uniform(*camera.exposure.ev_offset))
    params = sensor.draw(camera.sensor, rng)
    exposed = exposure.meter(transparent, camera.exposure, offset, tone.linear_white(camera.tone))
    noise = params["noise"]
    fields = [None, None]
    if noise is not None:
        fields[0] = rng.standard_normal(transparent.shape, np.float32)
        fields[1] = rng.standard_normal(transparent.shape, np.float32) if noise["independent"] else fields[0]
    images = [
        None if img is None else _develop(img, exposed["scale"], params, z, camera.tone)
        for img, z in zip((transparent, opaque), fields, strict=True)
    ]
    meta = {"tone": camera.tone, "exposure": exposed, "sensor": params}
    return DevelopedPair(images[0], images[1], meta)


def develop_image(linear: np.ndarray, meta: dict, z: np.ndarray | None = None) -> np.ndarray:
    """Re-develop one linear image (e.g. transparent.exr) with the recorded meta.json["imaging"]; exact
    when the sample has no noise (noise needs the field `z`, which is not stored)."""
    return _develop(linear, meta["exposure"]["scale"], meta["sensor"], z, meta["tone"])


def _develop(linear: np.ndarray, scale: float, params: dict, z, curve: str) -> np.ndarray:
    x = sensor.optics(np.nan_to_num(linear, nan=0.0).astype(np.float32) * np.float32(scale), params)
    if params["noise"] is not None and z is not None:
        x = sensor.add_noise(x, params["noise"], z)
    image = tone.to_uint8(tone.tone_map(x, curve))
    if params["jpeg_quality"] is not None:
        image = sensor.jpeg(image, params["jpeg_quality"])
    return image
