"""The shipped form of a trained network: ``model.pt``, weights plus everything needed to use them.

A model file holds the architecture and width, the camera the network works in (K at its image size:
frames are resampled into it, ``frames.to_camera``), the selected training step and its held-out
scores, and the provenance (recipe, samples, seed, command). It is read with ``weights_only=True``:
plain tensors and numbers, no pickled code. Anything else is refused naming the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from generator.benchmark.frames import BenchmarkInputError
from generator.benchmark.model import ARCHITECTURES, build_model

FORMAT = "opacify-depth-completion"
VERSION = 1
MODEL_FILE = "model.pt"


@dataclass
class ModelFile:
    model: torch.nn.Module
    architecture: str
    width: int
    K: np.ndarray  # the network's camera
    size: tuple[int, int]  # (W, H)
    provenance: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.provenance.get("name", "model"))


def save_model(path: Path, model: torch.nn.Module, width: int, K: np.ndarray, size, provenance: dict) -> Path:
    state = {
        "format": FORMAT,
        "version": VERSION,
        "architecture": model.architecture,
        "width": int(width),
        "K": [[float(v) for v in row] for row in np.asarray(K)],
        "size": [int(size[0]), int(size[1])],
        "provenance": json.loads(json.dumps(provenance, default=str)),  # plain types: weights_only reads them
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)
    return path


def _refuse(path: Path, why: str) -> BenchmarkInputError:
    return BenchmarkInputError(f"--model {path}: {why}")


def load_model(path: Path, device: torch.device | str = "cpu") -> ModelFile:
    """A model file, checked: its format, architecture, camera and every weight's name and shape."""
    path = Path(path)
    if not path.is_file():
        raise _refuse(path, "no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many types for damaged or foreign files
        raise _refuse(
            path, f"not a readable model file ({type(err).__name__}: {' '.join(str(err).split())[:160]})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise _refuse(
            path,
            f"not an Opacify depth-completion model (no format {FORMAT!r}; a training checkpoint.pt "
            f"is not a model file: use the run's {MODEL_FILE})",
        )
    if state.get("version") != VERSION:
        raise _refuse(path, f"model file version {state.get('version')!r}, this Opacify reads {VERSION}")
    architecture, width = state.get("architecture"), state.get("width")
    if architecture not in ARCHITECTURES or not isinstance(width, int) or not 1 <= width <= 256:
        raise _refuse(path, f"architecture {architecture!r} width {width!r}: allowed {ARCHITECTURES}, width 1-256")
    try:
        K = np.asarray(state["K"], np.float64)
        size = tuple(int(v) for v in state["size"])
    except (KeyError, TypeError, ValueError):
        raise _refuse(path, "no camera (K, size)") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or len(size) != 2 or min(size) < 16:
        raise _refuse(path, f"camera K {K.shape} size {size}: a finite 3x3 K and a size of at least 16x16 expected")
    model = build_model(architecture, width)
    weights = state.get("state_dict")
    expected = model.state_dict()
    if not isinstance(weights, dict):
        raise _refuse(path, "no weights")
    wrong = sorted(set(weights) ^ set(expected))
    wrong += [k for k in expected if k in weights and tuple(weights[k].shape) != tuple(expected[k].shape)]
    if wrong:
        raise _refuse(
            path,
            f"its weights do not fit the {architecture} network of width {width} "
            f"({len(wrong)} differ, e.g. {wrong[0]})",
        )
    bad = [k for k, v in weights.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise _refuse(path, f"weights that are not finite ({len(bad)} tensors, e.g. {bad[0]})")
    model.load_state_dict(weights)
    return ModelFile(model.to(device).eval(), architecture, width, K, size, dict(state.get("provenance") or {}))
