"""The scene around the objects: the table (`table:`, `Table`), the material library of table and
room (`surfaces:`, `Surfaces`, families `SURFACE_FAMILIES`), the room (`room:`, `Room`), the lights
besides the HDR (`lights:`, `Lights`, `LIGHT_KINDS`), how the objects come to rest and the
container they may be dropped into (`placement:`, `Placement`, `ContainerSettings`,
`CONTAINER_KINDS`) and the HDR lighting (`environment:`, `Environment`). generator.scene builds
each of them from these settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from generator.recipe.base import CountRange, Range, Strict, UnitRange, _bounded, _positive_up_to


class Table(Strict):
    size: Annotated[Range, _bounded(0.3, 20.0)] = Field(
        (1.2, 2.0), description="side length of the square table top in metres"
    )
    textures: list[Literal["plain", "checker", "noise", "wood", "marble", "tiles"]] = Field(
        ["plain", "checker", "noise", "wood", "marble", "tiles"],
        description="procedural table textures (surface: pattern)",
    )
    roughness: UnitRange = Field((0.3, 0.9), description="table roughness (surface: pattern)")
    surface: Literal["pattern", "library"] = Field(
        "pattern",
        description="pattern: one of `textures` in two colours; library: a material family of `surfaces` "
        "(or a user PBR set) that may cover a table",
    )

    @field_validator("textures")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise ValueError("at least one texture is required")
        return v


# the procedural PBR material families; their randomized parameters are data, assets/materials.yaml
SURFACE_FAMILIES = (
    "wood",
    "marble",
    "tiles",
    "fabric",
    "concrete",
    "plaster",
    "brushed_metal",
    "laminate",
    "cardboard",
    "brick",
    "terrazzo",
    "granite",
)


class Surfaces(Strict):
    """The material library (docs/scenes.md) for the table (table.surface: library) and the room."""

    families: list[Literal[SURFACE_FAMILIES]] = Field(
        list(SURFACE_FAMILIES),
        min_length=1,
        description=f"procedural families to draw from (each covers the surfaces assets/materials.yaml gives it), "
        f"from {list(SURFACE_FAMILIES)}",
    )
    pbr_folders: list[Path] = Field(
        [],
        description="folders of user PBR texture sets (ambientCG / Poly Haven naming: *_Color, *_Roughness, "
        "*_NormalGL, optional *_Displacement); incomplete sets are skipped with a warning",
    )
    pbr_probability: float = Field(
        0.5, ge=0, le=1, description="chance that a surface is one of the user PBR sets (when pbr_folders has any)"
    )
    pbr_tile_m: Annotated[Range, _bounded(0.05, 20.0)] = Field(
        (0.5, 2.0), description="metres one repeat of a PBR texture covers"
    )


class Room(Strict):
    """A room around the table: floor, four walls (one may have a window), a shelf; the table stands
    on legs on the floor. The HDR lights the open top and shows through the window. Off by default."""

    enabled: bool = Field(False, description="build the room (and give the table legs)")
    size: Annotated[Range, _bounded(2.0, 40.0)] = Field(
        (4.0, 7.0), description="floor side lengths in metres (each side drawn separately)"
    )
    wall_height: Annotated[Range, _bounded(1.0, 10.0)] = Field((2.5, 3.0), description="wall height in metres")
    table_height: Annotated[Range, _bounded(0.2, 2.0)] = Field(
        (0.72, 0.95), description="table top height above the floor in metres"
    )
    window_probability: float = Field(0.6, ge=0, le=1, description="chance that one wall has a window")
    shelf_probability: float = Field(0.5, ge=0, le=1, description="chance of a wall shelf with books")


LIGHT_KINDS = ("area", "spot")


class Lights(Strict):
    """Area and spot lights aimed at the table, for highlights on the glass (besides the HDR)."""

    count: CountRange = Field((0, 0), description="lights per scene (0: HDR lighting only)")
    kinds: list[Literal[LIGHT_KINDS]] = Field(
        list(LIGHT_KINDS), min_length=1, description=f"light kinds, from {list(LIGHT_KINDS)}"
    )
    power_w: _positive_up_to(1e5) = Field((40.0, 300.0), description="light power in W (Blender's units)")
    distance: Annotated[Range, _bounded(0.2, 20.0)] = Field(
        (1.0, 2.0), description="distance from the table centre in metres"
    )
    elevation_deg: Annotated[Range, _bounded(5.0, 90.0)] = Field(
        (35.0, 80.0), description="elevation above the table plane in degrees"
    )
    size: _positive_up_to(5.0) = Field(
        (0.1, 0.5), description="area light side / spot light radius in metres (soft shadows)"
    )
    spot_angle_deg: Annotated[Range, _bounded(1.0, 180.0)] = Field(
        (40.0, 90.0), description="spot cone angle in degrees"
    )
    temperature_k: Annotated[Range, _bounded(1000.0, 20000.0)] = Field(
        (2700.0, 6500.0), description="colour temperature in kelvin (black body)"
    )


CONTAINER_KINDS = ("tray", "bin", "box")


class ContainerSettings(Strict):
    """A tray, bin or cardboard box on the table that the objects are dropped into (docs/scenes.md)."""

    probability: float = Field(
        0.0, ge=0, le=1, description="chance that a scene's objects are dropped into a container (drop and pile)"
    )
    kinds: list[Literal[CONTAINER_KINDS]] = Field(
        list(CONTAINER_KINDS), min_length=1, description=f"container kinds, from {list(CONTAINER_KINDS)}"
    )


class Placement(Strict):
    """How objects come to rest: today's rest poses, or a physics drop (PyBullet, docs/scenes.md)."""

    mode: Literal["rest", "drop", "pile"] = Field(
        "rest",
        description="rest: stable poses on disjoint footprints (no physics); drop: objects fall from random "
        "orientations, scattered (lying, leaning); pile: dropped one by one onto each other (stacked clutter)",
    )
    spread: float = Field(
        0.6, gt=0, le=10, description="drop: radius of the drop area relative to rest placement's (pile: 0.25 x)"
    )
    friction: UnitRange = Field((0.4, 0.8), description="contact friction, drawn per scene")
    restitution: Annotated[Range, _bounded(0.0, 0.9)] = Field((0.0, 0.2), description="bounciness, drawn per scene")
    max_seconds: float = Field(
        4.0, ge=0.1, le=60, description="simulated seconds a drop may take to settle (pile: per object)"
    )
    container: ContainerSettings = ContainerSettings()


class Environment(Strict):
    """Random HDR lighting: the bpy package's studio HDRIs, procedural skies, user folders."""

    blender_weight: float = Field(
        1.0, ge=0, le=1e6, description="relative weight of the HDRIs bpy ships (studiolights/world)"
    )
    procedural_weight: float = Field(
        1.0, ge=0, le=1e6, description="relative weight of procedural HDRs synthesized here"
    )
    folder_weight: float = Field(1.0, ge=0, le=1e6, description="relative weight of the user folders' .hdr/.exr files")
    folders: list[Path] = Field(
        [], description="folders of user .hdr/.exr equirectangular maps, relative to the recipe"
    )
    strength: Annotated[Range, _bounded(0.0, 1000.0)] = Field((0.7, 1.5), description="background strength multiplier")
    rotation_deg: Annotated[Range, _bounded(-720.0, 720.0)] = Field(
        (0.0, 360.0), description="rotation about the world Z axis in degrees"
    )

    @model_validator(mode="after")
    def _some_source(self):
        total = self.blender_weight + self.procedural_weight + (self.folder_weight if self.folders else 0)
        if total <= 0:
            raise ValueError("all environment weights are 0: nothing to sample from")
        return self
