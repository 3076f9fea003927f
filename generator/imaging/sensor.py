"""The imaging sensor between exposed linear light and the tone curve (docs/camera.md "Sensor model").

Every effect is seeded per sample and applied to both images of the pair alike, so the pair stays
comparable and every label pixel-aligned:

- vignetting: radial falloff 1 - s * (r / r_corner)**2, s the share of light lost in the corners;
- white-balance error: red and blue gains of 2**N(0, error) stops relative to green;
- shot + read noise: the Poisson-Gaussian model in electrons (Foi et al. 2008). A linear value x
  (1.0 = full well after exposure) collects x * full_well electrons; their variance is the electron
  count (shot) plus read_noise**2. It is drawn as the heteroscedastic normal approximation
  x + sigma(x) * z with sigma(x)**2 = x / full_well + (read_noise / full_well)**2, so one standard-normal
  field z can serve both images (the default) or each image its own (`noise.independent`);
- JPEG: the 8-bit image through OpenCV's JPEG encoder at `jpeg_quality` and back.
"""

from __future__ import annotations

import numpy as np

from generator.recipe import CameraSensor


def draw(settings: CameraSensor, rng: np.random.Generator) -> dict:
    """The seeded parameters of one sample (meta.json["imaging"]["sensor"]). Draws happen in a fixed
    order whatever is enabled, so turning one effect on leaves the others' draws unchanged."""
    wb_stops = rng.normal(0.0, 1.0, 2) * settings.white_balance_error
    vignetting = float(rng.uniform(*settings.vignetting))
    n = settings.noise
    full_well = float(rng.uniform(*n.full_well_e))
    read_noise = float(rng.uniform(*n.read_noise_e))
    params = {
        "white_balance_gains": [float(2.0 ** wb_stops[0]), 1.0, float(2.0 ** wb_stops[1])],
        "vignetting": vignetting,
        "noise": None,
        "jpeg_quality": settings.jpeg_quality,
    }
    if n.enabled:
        params["noise"] = {"full_well_e": full_well, "read_noise_e": read_noise, "independent": n.independent}
    return params


def vignette(height: int, width: int, strength: float) -> np.ndarray:
    """(H, W) gain: 1 at the image centre, 1 - strength in the corners."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((x - (width - 1) / 2) ** 2 + (y - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    return (1.0 - strength * r2).astype(np.float32)


def optics(linear: np.ndarray, params: dict) -> np.ndarray:
    """Vignetting and white-balance gains (deterministic, the same for both images)."""
    out = linear * np.asarray(params["white_balance_gains"], np.float32)
    if params["vignetting"] > 0:
        out = out * vignette(*linear.shape[:2], params["vignetting"])[..., None]
    return out


def noise_sigma(linear: np.ndarray, full_well_e: float, read_noise_e: float) -> np.ndarray:
    """Std-dev of the Poisson-Gaussian noise at linear value `linear` (1.0 = full well)."""
    return np.sqrt(np.maximum(linear, 0.0) / full_well_e + (read_noise_e / full_well_e) ** 2)


def add_noise(linear: np.ndarray, noise: dict, z: np.ndarray) -> np.ndarray:
    """`linear` plus shot and read noise drawn with the standard-normal field `z` (same shape)."""
    sigma = noise_sigma(linear, noise["full_well_e"], noise["read_noise_e"])
    return (linear + sigma * z).astype(np.float32)


def jpeg(image8: np.ndarray, quality: int) -> np.ndarray:
    """An 8-bit RGB image through JPEG at `quality` (OpenCV's libjpeg, 4:2:0 like cameras) and back."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image8[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
