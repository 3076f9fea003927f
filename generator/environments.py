"""The HDR pool: HDRIs the bpy package ships, procedural HDRs synthesized here, user folders.

Nothing here imports bpy: the bpy package's data folder is found from its install location.
"""

from __future__ import annotations

import colorsys
import hashlib
import importlib.util
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

HDR_EXTENSIONS = (".hdr", ".exr")


@lru_cache(maxsize=1)
def blender_hdris() -> tuple[Path, ...]:
    """The equirectangular studio-light HDRIs inside the installed bpy package (sorted)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return ()
    found = []
    for root in spec.submodule_search_locations:
        found += Path(root).glob("*/datafiles/studiolights/world/*.exr")
    return tuple(sorted(found, key=lambda p: p.name))


def folder_hdris(folders) -> tuple[Path, ...]:
    files = []
    for folder in folders:
        files += [p for p in Path(folder).rglob("*") if p.suffix.lower() in HDR_EXTENSIONS]
    return tuple(sorted(files))


def sample_procedural_params(rng: np.random.Generator) -> dict:
    """Parameters of a sky + sun + softboxes environment (all plain floats)."""
    hue = float(rng.uniform(0.5, 0.7))
    return {
        "zenith": list(colorsys.hsv_to_rgb(hue, float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.3, 1.0)))),
        "horizon": list(colorsys.hsv_to_rgb(hue, float(rng.uniform(0.0, 0.3)), float(rng.uniform(0.6, 1.2)))),
        "ground": list(colorsys.hsv_to_rgb(float(rng.uniform(0, 1)), float(rng.uniform(0, 0.4)), float(rng.uniform(0.1, 0.5)))),
        "sun_azimuth": float(rng.uniform(0, 2 * np.pi)),
        "sun_elevation": float(rng.uniform(0.15, 1.3)),
        "sun_intensity": float(rng.uniform(0, 300)),
        "sun_size": float(rng.uniform(0.02, 0.06)),
        "softboxes": [
            {
                "azimuth": float(rng.uniform(0, 2 * np.pi)),
                "elevation": float(rng.uniform(0.1, 1.2)),
                "width": float(rng.uniform(0.1, 0.5)),
                "height": float(rng.uniform(0.1, 0.4)),
                "intensity": float(rng.uniform(2, 20)),
            }
            for _ in range(int(rng.integers(0, 4)))
        ],
    }


def procedural_hdr(params: dict, width: int = 512) -> np.ndarray:
    """Equirectangular float32 image (width/2, width, 3), a pure function of `params`.

    Layout matches Blender's Environment Texture: column u -> azimuth, row 0 = zenith.
    """
    h = width // 2
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(h) + 0.5) / h
    phi = (u - 0.5) * 2 * np.pi  # azimuth, Blender: u=0.5 looks along -Y... only relative angles matter
    theta = (0.5 - v) * np.pi  # elevation, +pi/2 at the top row
    az, el = np.meshgrid(phi, theta)
    zen, hor, gnd = (np.asarray(params[k], np.float32) for k in ("zenith", "horizon", "ground"))
    t = np.clip(el / (np.pi / 2), 0, 1)[..., None] ** 0.5
    sky = hor * (1 - t) + zen * t
    img = np.where(el[..., None] >= 0, sky, gnd * np.clip(1 + el[..., None], 0.3, 1))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)

    def toward(azimuth, elevation):
        d = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        return np.arccos(np.clip(dirs @ d, -1, 1))

    angle = toward(params["sun_azimuth"], params["sun_elevation"])
    sun = params["sun_intensity"] * np.exp(-0.5 * (angle / params["sun_size"]) ** 2)
    img = img + sun[..., None] * np.array([1.0, 0.95, 0.85])
    for box in params["softboxes"]:
        daz = np.angle(np.exp(1j * (az - box["azimuth"])))
        inside = (np.abs(daz) < box["width"]) & (np.abs(el - box["elevation"]) < box["height"])
        img = img + inside[..., None] * box["intensity"]
    return img.astype(np.float32)


def procedural_name(params: dict) -> str:
    """Content name of a procedural HDR: identical params give the identical file."""
    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    return f"{digest}.exr"


def materialize_procedural(params: dict, folder: Path, width: int = 512) -> Path:
    """Write the procedural HDR into `folder` once (content-named), return its path."""
    from .exr import write_exr

    path = Path(folder) / procedural_name(params)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, {"RGB": procedural_hdr(params, width)})
    return path
