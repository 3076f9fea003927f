"""The label passes: a compositor that writes every pass of a render to one multilayer EXR, and the
render that reads it back (image, depth, normals, object and material ids, in image row order).
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

import bpy
import numpy as np

from generator.image_codecs import read_exr
from generator.render.cycles import compat

SAMPLE_COUNT_SOCKET = "Debug Sample Count"


def configure_passes(scene, directory: Path) -> Path:
    """Enable the label passes and a compositor whose File Output node writes them all to one
    multilayer EXR per render; returns that file's path."""
    scene.render.engine = "CYCLES"  # the Render Layers node offers the engine's passes
    layer = scene.view_layers[0]
    layer.use_pass_z = layer.use_pass_normal = True
    layer.use_pass_object_index = layer.use_pass_material_index = True
    scene.render.use_compositing = True
    tree, render_layers, file_output = compat.file_output_tree(scene)
    path = Path(compat.set_file_output_path(file_output, scene, str(directory), "passes"))
    file_output.format.color_depth = "32"
    file_output.format.exr_codec = "NONE"
    for socket, name, kind in compat.PASS_SOCKETS:
        compat.link_file_output(tree, render_layers.outputs[socket], file_output, name, kind)
    layer.cycles.pass_debug_sample_count = True  # the samples adaptive sampling took (meta.json)
    count = render_layers.outputs.get(SAMPLE_COUNT_SOCKET)
    if count is not None:
        compat.link_file_output(tree, count, file_output, "SampleCount", "FLOAT")
    return path


def samples_taken(passes: dict[str, np.ndarray], samples: int) -> dict | None:
    """Mean and max samples per pixel of a render (Cycles stores the count over the sample cap)."""
    count = passes.get("SampleCount.V")
    if count is None:
        return None
    taken = np.nan_to_num(count) * samples
    return {"mean": round(float(taken.mean()), 2), "max": int(round(float(taken.max())))}


def render_passes(scene, passes_path: Path) -> dict[str, np.ndarray]:
    """Render `scene` once; its compositor writes every pass to `passes_path` (a multilayer EXR)."""
    passes_path.unlink(missing_ok=True)
    with _quiet_stdout():  # Blender prints "Saved: ..." per render; keep the progress bar clean
        bpy.ops.render.render(write_still=False, scene=scene.name)
    if not passes_path.exists():
        raise RuntimeError(f"Cycles wrote no passes file {passes_path}")
    # Blender keeps rows bottom-up in memory, EXR files top-down: read_exr gives image order.
    return read_exr(passes_path)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (Blender's own logging) for the duration of a render."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
