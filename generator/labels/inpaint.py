"""Inpainting augmentation: remove the pose plate, keep the objects
(Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.4 Inpainting).

Two steps, as in that paper's Figure 1: (1) inpaint every object pixel, plate included, so the background
(table, water, environment) fills them; (2) alpha-blend the objects back from the render, with a
mask that leaves the plate out. Step 1 never sees a partial object, so the inpainter cannot grow
object fragments into the hole. OpenCV's Telea / Navier-Stokes inpainting is the default; a
user's inpainter (e.g. a diffusion model) plugs in as ``"package.module:function"``, called as
``function(image_rgb_uint8, mask_bool) -> image_rgb_uint8``. Pure numpy + OpenCV.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable

import numpy as np

from generator.scene.description import SCENERY

Inpainter = Callable[[np.ndarray, np.ndarray], np.ndarray]


def load_inpainter(name: str, radius_px: float) -> Inpainter:
    """'telea' | 'ns' | 'module:function' -> an inpainter. A hook is user code: it runs only after
    its module is found without importing it (not a standard-library module), and it must be a
    Python function callable as function(image, mask). Problems raise ValueError naming the hook."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    if name in ("telea", "ns"):
        flag = cv2.INPAINT_TELEA if name == "telea" else cv2.INPAINT_NS
        return lambda image, mask: cv2.inpaint(image, mask.astype(np.uint8) * 255, radius_px, flag)
    module, _, attr = name.partition(":")
    _check_hook_module(name, module)
    try:
        fn = getattr(importlib.import_module(module), attr)
    except Exception as err:  # noqa: BLE001 - the user's module may raise anything while it loads
        raise ValueError(f"augment.inpainter {name!r}: cannot import it ({type(err).__name__}: {err})") from None
    _check_hook_function(name, fn)
    return fn


def _check_hook_module(name: str, module: str) -> None:
    """Before importing: importing a module runs it (`this` prints, `antigravity` opens a browser)."""
    top = module.split(".")[0]
    if top in sys.stdlib_module_names or top in sys.builtin_module_names:
        raise ValueError(f"augment.inpainter {name!r}: {top!r} is a standard-library module, not an inpainter hook")
    try:
        found = importlib.util.find_spec(top) is not None  # a top-level name: finds without importing
    except (ImportError, ValueError):
        found = False
    if not found:
        raise ValueError(f"augment.inpainter {name!r}: cannot import it (no module named {top!r})")


def _check_hook_function(name: str, fn) -> None:
    if not callable(fn):
        raise ValueError(f"augment.inpainter {name!r}: not callable")
    if not (inspect.isfunction(fn) or inspect.ismethod(fn)):  # builtins (os.system), classes, ufuncs
        raise ValueError(f"augment.inpainter {name!r}: not a Python function (got {type(fn).__name__})")
    try:
        inspect.signature(fn).bind(None, None)
    except TypeError:
        raise ValueError(
            f"augment.inpainter {name!r}: signature {inspect.signature(fn)} cannot be called as function(image, mask)"
        ) from None


def augment(
    image: np.ndarray,
    mask_obj: np.ndarray,
    remove_ids,
    keep_ids,
    inpainter: Inpainter,
    grow_px: int = 2,
    feather_px: float = 1.0,
) -> np.ndarray:
    """The image (H,W,3 uint8) with the objects `remove_ids` (the plate) replaced by background and
    the objects `keep_ids` kept. `grow_px` widens the hole over anti-aliased silhouettes."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    fill = np.isin(mask_obj, list(remove_ids) + list(keep_ids))
    if grow_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
        fill = cv2.dilate(fill.astype(np.uint8), kernel) > 0
    background = np.asarray(inpainter(np.ascontiguousarray(image), fill), np.uint8)
    if background.shape != image.shape:
        raise ValueError(f"inpainter returned shape {background.shape}, expected {image.shape}")
    alpha = np.isin(mask_obj, list(keep_ids)).astype(np.float32)
    if feather_px > 0:  # a soft edge across the silhouettes' anti-aliased pixels
        alpha = cv2.GaussianBlur(alpha, (0, 0), feather_px)
    alpha = alpha[..., None]
    return np.clip(alpha * image + (1 - alpha) * background + 0.5, 0, 255).astype(np.uint8)


def plate_and_objects(objects) -> tuple[list[int], list[int]]:
    """(ids to remove: the marker plate, ids to keep: every object that is not the set)."""
    remove = [o.id for o in objects if o.category == "marker_plate"]
    keep = [o.id for o in objects if o.category not in SCENERY]
    return remove, keep
