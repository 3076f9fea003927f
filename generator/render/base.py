"""What every renderer is: the `Renderer` protocol, its named capabilities, the registry, `RawRender`.

bpy-free and mitsuba-free: the registry names each renderer as "module:Class" and imports it only
when asked for (`renderer_class`, `create`), so the run layer and the dataset encoder can use these
names without loading a render engine. A recipe's outputs say which capabilities it needs
(`needs_of`); `check_capabilities` fails before any render when the configured renderers lack one.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from generator.recipe import Recipe
    from generator.scene.description import SceneDescription

# -- capabilities: what a renderer can render for a sample ---------------------------------------
LABELS = "labels"  # the transparent image and its label passes (depth, normals, object and material ids)
RGB_PAIR = "rgb_pair"  # the opaque (metallic) twin of the transparent image as well
DEPTH_BEHIND = "depth_behind"  # z-depth seen through the glass (transparent materials invisible), and of its far side
IR_PAIR = "ir_pair"  # left and right IR images of the active-stereo sensor (projected dot pattern)
STOKES = "stokes"  # Stokes images S0..S3 of a polarized render
CONTENT_DEPTHS = "content_depths"  # z-depth of the contents (liquids) alone, and of the scene without them
CAPABILITIES = (LABELS, RGB_PAIR, DEPTH_BEHIND, IR_PAIR, STOKES, CONTENT_DEPTHS)


@dataclass
class RawRender:
    """What one sample's Cycles renders give, before label post-processing (all HxW[xC] float32)."""

    transparent: np.ndarray  # linear RGB
    opaque: np.ndarray | None  # linear RGB (None without RGB_PAIR: the recipe's outputs have no opaque image)
    depth: np.ndarray  # Cycles z-depth; huge where nothing was hit
    normal_world: np.ndarray
    object_index: np.ndarray
    material_index: np.ndarray
    timings: dict = field(default_factory=dict)
    depth_behind: np.ndarray | None = None  # DEPTH_BEHIND: z-depth with transparent materials invisible
    depth_exit: np.ndarray | None = None  # DEPTH_BEHIND: z-depth of the glass' far side along the ray, 0 = none
    ir_pair: tuple | None = None  # IR_PAIR: (left, right) IR images of the active-stereo sensor model
    per_object_ids: list | None = None  # object ids of per_object_depth's planes (desc.render.per_object)
    per_object_depth: np.ndarray | None = None  # (N, H, W) z-depth of each object rendered alone, 0 = miss
    content_index: np.ndarray | None = None  # ids of the contents (liquids) rendered alone, 0 = none
    content_depth: np.ndarray | None = None  # z-depth of that render (huge where nothing was hit)
    depth_empty: np.ndarray | None = None  # CONTENT_DEPTHS: z-depth of the scene without its contents, 0 = none
    samples_taken: dict | None = None  # per image ("transparent", "opaque"): mean and max samples per pixel


@runtime_checkable
class Renderer(Protocol):
    """A render engine adapter. `render` gives what `needs` (a subset of `capabilities`) asks for:
    Cycles a RawRender, Mitsuba a StokesRender."""

    capabilities: frozenset[str]  # declared by the class: what `render` can fulfil
    device_used: str  # the device it renders on ("cpu", "optix", "cuda", "llvm", ...)

    def render(self, desc: SceneDescription, needs: frozenset[str]) -> Any: ...

    def close(self) -> None: ...


# -- registry ------------------------------------------------------------------------------------
RENDERERS = {
    "cycles": "generator.render.cycles.session:CyclesRenderer",
    "mitsuba": "generator.render.mitsuba.stokes:MitsubaRenderer",
}


def renderer_class(name: str) -> type:
    """The class registered as `name`, imported now (this imports its engine)."""
    if name not in RENDERERS:
        raise ValueError(f"unknown renderer {name!r}; allowed: {', '.join(sorted(RENDERERS))}")
    module, _, cls = RENDERERS[name].partition(":")
    return getattr(importlib.import_module(module), cls)


def create(name: str, root: str | Path, **options) -> Renderer:
    """A renderer `name` for the dataset at `root` (its assets), with the class's own `options`."""
    return renderer_class(name)(root, **options)


def preflight(name: str, recipe: Recipe) -> Any:
    """Renderer `name`'s answer, before any render, to "can you render `recipe` on this machine?":
    its class's `preflight(recipe)` (Mitsuba: the variant it will load), which raises when it cannot.
    None for a renderer without such a check. Imports the engine."""
    check = getattr(renderer_class(name), "preflight", None)
    return None if check is None else check(recipe)


# -- what a recipe needs --------------------------------------------------------------------------
def needs_of(recipe: Recipe) -> frozenset[str]:
    """The capabilities the recipe's outputs need from its renderers."""
    outputs, needs = recipe.outputs, {LABELS}
    if "opaque" in outputs:
        needs.add(RGB_PAIR)
    if "depth_raw" in outputs:
        needs.add(IR_PAIR if recipe.sensor_depth.model == "stereo" else DEPTH_BEHIND)
    if "stokes" in outputs:
        needs.add(STOKES)
    if {"depth_content", "depth_empty"} & set(outputs):
        needs.add(CONTENT_DEPTHS)
    return frozenset(needs)


WHY = {  # what in a recipe asks for each capability (error messages)
    LABELS: "every sample",
    RGB_PAIR: "outputs: opaque",
    DEPTH_BEHIND: "outputs: depth_raw with sensor_depth.model rule",
    IR_PAIR: "outputs: depth_raw with sensor_depth.model stereo",
    STOKES: "outputs: stokes",
    CONTENT_DEPTHS: "outputs: depth_content or depth_empty",
}


def check_capabilities(needs: Iterable[str], names: Iterable[str]) -> None:
    """ValueError naming each needed capability none of the renderers `names` declares (before any
    render: the classes are imported, not created)."""
    names = list(names)
    have = frozenset().union(*(renderer_class(n).capabilities for n in names))
    order = {c: i for i, c in enumerate(CAPABILITIES)}
    missing = sorted(set(needs) - have, key=lambda c: (order.get(c, len(order)), c))
    if missing:
        raise ValueError(
            "the recipe needs "
            + "; ".join(f"{c} ({WHY.get(c, 'asked for')})" for c in missing)
            + f", which no configured renderer ({', '.join(names)}) can render"
        )
