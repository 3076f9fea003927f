"""The whole recipe: the top-level `Recipe` (name, seed, samples, sharding, the `outputs` from
`OUTPUTS`, and one field per section of the other modules) and what makes a whole recipe valid
beyond its fields. `_validate` turns a mapping into a `Recipe`, or into a `RecipeError` whose
problems name each field (`_problem`, `_model_at`); then it makes the recipe-relative folders
absolute (`_resolve_paths`) and refuses settings that are valid alone but not together
(`_combinations`, `_room_problem`, `_min_markers_problem`, `ROOM_MARGIN`). These live beside
`Recipe` rather than with the file loading because `Recipe.with_overrides` validates its copy the
same way: anywhere else, that module and this one would import each other.
"""

from __future__ import annotations

import typing
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator

from generator.recipe.base import FieldProblem, RecipeError, Strict
from generator.recipe.camera import CameraSettings
from generator.recipe.liquids import Contents, Liquids
from generator.recipe.markers import Inpainting, Markers
from generator.recipe.objects import Distractors, OpaqueTarget, TransparentObjects
from generator.recipe.render import RenderSettings
from generator.recipe.scene import Environment, Lights, Placement, Room, Surfaces, Table
from generator.recipe.sensor import Polarization, SensorDepth
from generator.recipe.underwater import Underwater

OUTPUTS = (
    "transparent",
    "opaque",
    "mask_obj",
    "mask_tr",
    "depth",
    "normal",
    "stokes",
    "plane_distance",
    "depth_raw",
    "per_object",
    "augmented",
    "mask_content",
    "depth_content",
    "depth_empty",
)
DEFAULT_OUTPUTS = OUTPUTS[:6]


class Recipe(Strict):
    """A dataset recipe. Every random choice flows from (seed, sample index)."""

    name: str = Field("dataset", pattern=r"^[A-Za-z0-9_-]+$", description="dataset name (safe file name)")
    seed: int = Field(0, ge=0, lt=2**63, description="master seed")
    samples: int = Field(8, ge=1, le=10_000_000, description="number of samples (views) to render")
    views_per_scene: int = Field(1, ge=1, le=1000, description="camera views rendered from each built scene")
    samples_per_shard: int = Field(100, ge=1, le=1_000_000, description="samples per WebDataset shard")
    split: str = Field("train", pattern=r"^[A-Za-z0-9_]+$", description="split name used in shard names")
    outputs: list[Literal[OUTPUTS]] = Field(
        list(DEFAULT_OUTPUTS),
        description=f"modalities written per sample, from {list(OUTPUTS)} "
        "(stokes = Mitsuba polarization; plane_distance = the distance map of Eq. 7 of 'Depth Estimation "
        "for Picking Transparent Objects Using a Polarization Camera'; "
        "depth_raw = simulated raw sensor depth; per_object = each object's own depth and mask, "
        "rendered alone; augmented = the transparent image with the marker plate inpainted away; "
        "mask_content = uint16 ids of the contents (liquids, solids) seen in their vessel, each linked to it in "
        "meta.json; depth_content = z-depth of the contents' first surface behind the glass, where mask_content "
        "is set; "
        "depth_empty = z-depth of the scene with the vessels empty)",
    )
    retries: int = Field(2, ge=0, le=100, description="re-tries of a failing sample before it is recorded as failed")
    render: RenderSettings = RenderSettings()
    camera: CameraSettings = CameraSettings()
    transparent: TransparentObjects = TransparentObjects()
    opaque_target: OpaqueTarget = OpaqueTarget()
    distractors: Distractors = Distractors()
    table: Table = Table()
    placement: Placement = Field(Placement(), description="rest poses or a physics drop/pile, containers")
    surfaces: Surfaces = Field(Surfaces(), description="material library and user PBR sets (table, room)")
    room: Room = Field(Room(), description="floor, walls, window, shelf around the table (off by default)")
    lights: Lights = Field(Lights(), description="area / spot lights besides the HDR (none by default)")
    liquids: Liquids = Field(Liquids(), description="liquid in the transparent vessels (none by default)")
    contents: Contents = Field(Contents(), description="pills, beans, pebbles, spoons in the vessels (none by default)")
    environment: Environment = Environment()
    polarization: Polarization = Polarization()
    markers: Markers = Field(Markers(), description="ArUco pose plate (off by default)")
    augment: Inpainting = Field(Inpainting(), description="inpainting augmentation (when `outputs` has augmented)")
    underwater: Underwater = Field(
        Underwater(), description="water volume, caustics and flat-port housing (off by default)"
    )
    sensor_depth: SensorDepth = Field(
        SensorDepth(), description="raw sensor depth model (when `outputs` has depth_raw)"
    )

    @field_validator("outputs")
    @classmethod
    def _outputs(cls, v):
        if not v:
            raise ValueError("at least one output is required")
        return list(dict.fromkeys(v))

    def with_overrides(self, render: dict | None = None, **overrides: Any) -> Recipe:
        """A copy with top-level fields (and `render` fields) replaced (CLI flags), validated again.
        A lower sample cap (`--render-samples`) takes the adaptive minimum and the twin's cap down with it."""
        data = self.model_dump()
        data.update({k: v for k, v in overrides.items() if v is not None})
        data["render"].update({k: v for k, v in (render or {}).items() if v is not None})
        quality, cap = data["render"].get("quality"), (render or {}).get("samples")
        for field in ("min_samples", "opaque_samples") if quality and cap is not None else ():
            if quality.get(field) is not None:
                quality[field] = min(quality[field], cap)
        return _validate(data, "<overrides>", base_dir=None)


_ASSET_EXTENSIONS = {
    "transparent": (".obj", ".ply", ".stl", ".glb", ".gltf"),
    "environment": (".hdr", ".exr"),
    "surfaces": (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff"),
}


def _resolve_paths(recipe: Recipe, base_dir: Path | None) -> list[tuple[str, Any, str]]:
    """Make recipe-relative folders absolute; report missing ones."""
    problems = []
    for section, attr in (("transparent", "mesh_folders"), ("environment", "folders"), ("surfaces", "pbr_folders")):
        model = getattr(recipe, section)
        resolved = []
        for i, folder in enumerate(getattr(model, attr)):
            path = folder if folder.is_absolute() or base_dir is None else (base_dir / folder)
            if not path.is_dir():
                problems.append((f"{section}.{attr}.{i}", str(folder), "an existing folder"))
            elif not any(p.suffix.lower() in _ASSET_EXTENSIONS[section] for p in path.rglob("*")):
                problems.append(
                    (
                        f"{section}.{attr}.{i}",
                        str(folder),
                        f"a folder holding {'/'.join(_ASSET_EXTENSIONS[section])} files",
                    )
                )
            resolved.append(path.resolve())
        object.__setattr__(model, attr, resolved)
    return problems


def _combinations(recipe: Recipe) -> list[tuple[str, Any, str]]:
    """Settings that are valid alone but not together."""
    markers = _min_markers_problem(recipe)
    if markers:
        return [markers]
    if recipe.placement.mode == "rest" and recipe.placement.container.probability > 0:
        return [
            (
                "placement.container.probability",
                recipe.placement.container.probability,
                "0 with placement.mode rest (objects fall into a container: mode drop or pile)",
            )
        ]
    if recipe.markers.enabled and recipe.placement.container.probability > 0:
        return [
            (
                "placement.container.probability",
                recipe.placement.container.probability,
                "0 with markers.enabled (objects are dropped on the pose plate, a container would hide it)",
            )
        ]
    if "augmented" in recipe.outputs and not recipe.markers.enabled:
        return [("outputs", "augmented", "augmented (plate inpainting) needs markers.enabled: true")]
    stereo = "depth_raw" in recipe.outputs and recipe.sensor_depth.model == "stereo"
    if stereo and recipe.camera.distortion.model != "none":  # the IR pair is a rectified pinhole pair
        return [("sensor_depth.model", "stereo", "rule with camera.distortion, or stereo with distortion model none")]
    room = _room_problem(recipe)
    if room:
        return [room]
    if not recipe.underwater.enabled:
        return []
    dry = [o for o in ("stokes", "depth_raw") if o in recipe.outputs]
    if dry:  # neither Mitsuba scene nor the stereo-IR sensor model has the water medium
        return [("outputs", dry, "with underwater.enabled: outputs other than stokes and depth_raw")]
    return []


ROOM_MARGIN = 0.3  # metres between the farthest camera and a wall


def _room_problem(recipe: Recipe) -> tuple[str, Any, str] | None:
    """A room the cameras would leave, or a room under water."""
    room = recipe.room
    if not room.enabled:
        return None
    if recipe.underwater.enabled:
        return ("room.enabled", True, "false with underwater.enabled (the water volume is the scene's box)")
    reach = recipe.camera.distance[1] + ROOM_MARGIN
    if room.size[0] / 2 < reach:
        return (
            "room.size",
            list(room.size),
            f"a smallest side of at least {2 * reach:g} m = 2 x (camera.distance's largest "
            f"{recipe.camera.distance[1]:g} m + {ROOM_MARGIN:g} m), so every camera is inside the room",
        )
    return None


def _min_markers_problem(recipe: Recipe) -> tuple[str, Any, str] | None:
    """camera.framing.min_markers asking for more whole markers than the scene's plate has."""
    wanted, m = recipe.camera.framing.min_markers, recipe.markers
    if wanted == 0:
        return None
    if not m.enabled:
        return ("camera.framing.min_markers", wanted, "0 without a pose plate (markers.enabled: false)")
    cells = m.rows * m.cols - (max(m.rows - 2, 0) * max(m.cols - 2, 0) if m.layout == "border" else 0)
    on_plate = min(cells, m.count or cells, len(m.ids) or cells)
    if wanted > on_plate:
        return ("camera.framing.min_markers", wanted, f"at most the plate's {on_plate} markers")
    return None


def _validate(data: Any, source: str, base_dir: Path | None) -> Recipe:
    if not isinstance(data, dict):
        raise RecipeError(source, [("<root>", data, "a mapping of recipe fields")])
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as err:
        raise RecipeError(source, [_problem(e) for e in err.errors()]) from None
    problems = _resolve_paths(recipe, base_dir) + _combinations(recipe)
    if problems:
        raise RecipeError(source, problems)
    return recipe


def _problem(e: dict) -> tuple[str, Any, str]:
    """(field path, value, what is allowed) of one pydantic error."""
    loc, value = list(e["loc"]), e.get("input")
    allowed = e["msg"].removeprefix("Value error, ")
    cause = e.get("ctx", {}).get("error")
    if isinstance(cause, FieldProblem):  # a section's validator about one of its fields
        loc.append(cause.field)
        value = cause.value
    if e["type"] == "extra_forbidden":
        parent = _model_at(tuple(loc[:-1]))
        allowed = f"unknown field; allowed: {sorted(parent.model_fields)}" if parent else "unknown field"
    return ".".join(str(p) for p in loc) or "<root>", value, allowed


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The model class at an error location (descending through dict[str, Model] fields)."""
    model: Any = Recipe
    parts = list(loc)
    while parts:
        field = model.model_fields.get(parts.pop(0)) if isinstance(model, type) else None
        if field is None:
            return None
        annotation = field.annotation
        args = typing.get_args(annotation)
        if typing.get_origin(annotation) is dict and args and _is_model(args[1]) and parts:
            parts.pop(0)  # the dict key, e.g. a material class name
            annotation = args[1]
        if not _is_model(annotation):
            return None
        model = annotation
    return model


def _is_model(annotation) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)
