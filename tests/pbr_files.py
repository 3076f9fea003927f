"""Tiny PBR texture sets on disk in the ambientCG / Poly Haven naming, for tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

MAPS = {"color": "Color", "roughness": "Roughness", "normal": "NormalGL", "displacement": "Displacement"}


def write_pbr_set(
    folder: Path, name: str = "Planks001_1K-PNG", leave_out: tuple[str, ...] = (), size: int = 32
) -> Path:
    """An ambientCG-named set of `size`-pixel PNG maps (stripes of colour, height and a matching
    normal map) under folder/name/; `leave_out` names maps to omit."""
    target = Path(folder) / name
    target.mkdir(parents=True, exist_ok=True)
    x = np.linspace(0, 4 * np.pi, size)
    height = (0.5 + 0.5 * np.sin(x))[None, :].repeat(size, 0)
    slope = np.gradient(height, axis=1)
    normal = np.dstack([np.full_like(height, 0.5), 0.5 - 2 * slope, np.ones_like(height)])  # BGR: z, y, x
    images = {
        "color": np.dstack([40 + 60 * height, 90 + 80 * height, 160 + 60 * height]),
        "roughness": np.dstack([255 * (0.3 + 0.5 * height)] * 3),
        "normal": 255 * np.clip(normal, 0, 1),
        "displacement": np.dstack([255 * height] * 3),
    }
    for kind, suffix in MAPS.items():
        if kind not in leave_out:
            cv2.imwrite(str(target / f"{name}_{suffix}.png"), images[kind].astype(np.uint8))
    return target
