"""The shipped form of a trained network: ``model.pt``, weights plus everything needed to use them.

A model file holds the architecture and width, the camera the network works in (K at its image size:
frames are resampled into it, ``frames.to_camera``), the selected training step and its held-out
scores, and the provenance (recipe, samples, seed, command). It is read with ``weights_only=True``:
plain tensors and numbers, no pickled code. Anything else is refused naming the file.

The segmentation network's file (``opacify benchmark segmentation``, format ``opacify-segmentation``) is the
same with the colour baseline fitted on the same held-out frames; each reader refuses the other's file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from generator.benchmark.frames import BenchmarkInputError
from generator.benchmark.model import ARCHITECTURES, MASK_ARCHITECTURE, MaskUNet, build_model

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
    return _write(path, _model_state(FORMAT, VERSION, model, width, K, size, provenance))


def _model_state(fmt: str, version: int, model: torch.nn.Module, width: int, K: np.ndarray, size, provenance) -> dict:
    """What a model file holds: format, network, camera, provenance, weights (plain types and tensors)."""
    return {
        "format": fmt,
        "version": version,
        "architecture": model.architecture,
        "width": int(width),
        "K": [[float(v) for v in row] for row in np.asarray(K)],
        "size": [int(size[0]), int(size[1])],
        "provenance": json.loads(json.dumps(provenance, default=str)),  # plain types: weights_only reads them
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }


def _write(path: Path, state: dict) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)
    return path


def _refuse(path: Path, why: str) -> BenchmarkInputError:
    return BenchmarkInputError(f"--model {path}: {why}")


def _read_state(path: Path):
    """The file's contents, loaded with ``weights_only`` (refused naming the file when it does not load)."""
    if not path.is_file():
        raise _refuse(path, "no such file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many types for damaged or foreign files
        raise _refuse(
            path, f"not a readable model file ({type(err).__name__}: {' '.join(str(err).split())[:160]})"
        ) from None


def _camera(path: Path, state: dict) -> tuple[np.ndarray, tuple[int, ...]]:
    try:
        K = np.asarray(state["K"], np.float64)
        size = tuple(int(v) for v in state["size"])
    except (KeyError, TypeError, ValueError):
        raise _refuse(path, "no camera (K, size)") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or len(size) != 2 or min(size) < 16:
        raise _refuse(path, f"camera K {K.shape} size {size}: a finite 3x3 K and a size of at least 16x16 expected")
    return K, size


def _load_weights(path: Path, model: torch.nn.Module, state: dict, network: str) -> None:
    """Every weight of ``state`` checked against ``model``'s names and shapes and for finite values, then loaded."""
    weights = state.get("state_dict")
    expected = model.state_dict()
    if not isinstance(weights, dict):
        raise _refuse(path, "no weights")
    wrong = sorted(set(weights) ^ set(expected))
    wrong += [k for k in expected if k in weights and tuple(weights[k].shape) != tuple(expected[k].shape)]
    if wrong:
        raise _refuse(path, f"its weights do not fit {network} ({len(wrong)} differ, e.g. {wrong[0]})")
    bad = [k for k, v in weights.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise _refuse(path, f"weights that are not finite ({len(bad)} tensors, e.g. {bad[0]})")
    model.load_state_dict(weights)


def load_model(path: Path, device: torch.device | str = "cpu") -> ModelFile:
    """A model file, checked: its format, architecture, camera and every weight's name and shape."""
    path = Path(path)
    state = _read_state(path)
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
    K, size = _camera(path, state)
    model = build_model(architecture, width)
    _load_weights(path, model, state, f"the {architecture} network of width {width}")
    return ModelFile(model.to(device).eval(), architecture, width, K, size, dict(state.get("provenance") or {}))


# -- segmentation networks (``opacify benchmark segmentation``) -------------------------------------------

MASK_FORMAT = "opacify-segmentation"
MASK_VERSION = 1


@dataclass
class MaskModelFile:
    model: torch.nn.Module  # generator.benchmark.model.MaskUNet
    width: int
    K: np.ndarray  # the network's camera
    size: tuple[int, int]  # (W, H)
    colour: dict  # the colour baseline fitted on the same held-out frames (masks.ColourBaseline)
    provenance: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.provenance.get("name", "model"))


def save_mask_model(
    path: Path, model: torch.nn.Module, width: int, K: np.ndarray, size, colour: dict, provenance: dict
) -> Path:
    state = _model_state(MASK_FORMAT, MASK_VERSION, model, width, K, size, provenance)
    state["colour_baseline"] = dict(colour)
    return _write(path, state)


def load_mask_model(path: Path, device: torch.device | str = "cpu") -> MaskModelFile:
    """A segmentation model file, checked like ``load_model``'s (format, camera, every weight), with its
    colour baseline."""
    path = Path(path)
    state = _read_state(path)
    if not isinstance(state, dict) or state.get("format") != MASK_FORMAT:
        if isinstance(state, dict) and state.get("format") == FORMAT:
            raise _refuse(path, "a depth-completion model, not a segmentation one (opacify benchmark depth-completion)")
        raise _refuse(
            path,
            f"not an Opacify segmentation model (no format {MASK_FORMAT!r}; a training checkpoint.pt is not a "
            f"model file: use the segmentation run's {MODEL_FILE})",
        )
    if state.get("version") != MASK_VERSION:
        raise _refuse(path, f"model file version {state.get('version')!r}, this Opacify reads {MASK_VERSION}")
    width = state.get("width")
    if state.get("architecture") != MASK_ARCHITECTURE or not isinstance(width, int) or not 1 <= width <= 256:
        raise _refuse(
            path, f"architecture {state.get('architecture')!r} width {width!r}: {MASK_ARCHITECTURE!r}, width 1-256"
        )
    K, size = _camera(path, state)
    colour = state.get("colour_baseline")
    numbers = isinstance(colour, dict) and all(isinstance(colour.get(k), int | float) for k in ("sigma", "threshold"))
    if not numbers or not isinstance(colour.get("above"), bool):
        raise _refuse(path, "no colour baseline (sigma, threshold, above)")
    model = MaskUNet(width)
    _load_weights(path, model, state, f"the {MASK_ARCHITECTURE} network of width {width}")
    return MaskModelFile(model.to(device).eval(), width, K, size, dict(colour), dict(state.get("provenance") or {}))
