"""What the vessels hold: liquid (`liquids:`, `Liquids`, with its `LiquidType`s and the default
`LIQUID_TYPES`) and solid contents (`contents:`, `Contents`, with its `ContentKind`s, the kinds
`CONTENT_KINDS` and their defaults `CONTENT_DEFAULTS`). Both draw a type or kind by weight, so the
check that one weight is above 0 (`_weighted`) lives here too. generator.scene puts them in the
vessels.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator

from generator.recipe.base import IntRange, Range, Strict, UnitRange, _bounded, _positive_up_to


def _weighted(choices: dict, what: str) -> dict:
    """Choices drawn by weight (liquid types, content kinds) need one with a weight > 0."""
    if sum(c.weight for c in choices.values()) <= 0:
        raise ValueError(f"at least one {what} needs a weight > 0")
    return choices


class LiquidType(Strict):
    """A liquid: a dielectric with an absorption tint and density, and optional scattering (milk)."""

    weight: float = Field(1.0, ge=0, le=1e6, description="relative chance of this type")
    ior: Annotated[Range, _bounded(1.0, 2.0)] = Field((1.333, 1.333), description="index of refraction")
    color: tuple[UnitRange, UnitRange, UnitRange] = Field(
        ((0.95, 1.0), (0.95, 1.0), (0.95, 1.0)), description="linear-RGB tint ranges (r, g, b) of the absorption"
    )
    absorption_density: Annotated[Range, _bounded(0.0, 1e4)] = Field(
        (0.0, 1.0), description="absorption density in 1/m (coloured by `color`)"
    )
    scattering_density: Annotated[Range, _bounded(0.0, 1e5)] = Field(
        (0.0, 0.0), description="volume scattering density in 1/m (milk-like turbidity; 0: clear)"
    )


def _liquid(ior, color, absorption, scattering=(0.0, 0.0), weight=1.0) -> LiquidType:
    return LiquidType(weight=weight, ior=ior, color=color, absorption_density=absorption, scattering_density=scattering)


LIQUID_TYPES = {
    "water": _liquid((1.333, 1.333), ((0.9, 1.0), (0.95, 1.0), (0.95, 1.0)), (0.0, 2.0), weight=2.0),
    "juice": _liquid((1.34, 1.36), ((0.9, 1.0), (0.4, 0.7), (0.02, 0.15)), (20.0, 80.0), (5.0, 30.0)),
    "wine": _liquid((1.34, 1.36), ((0.45, 0.8), (0.01, 0.08), (0.04, 0.15)), (60.0, 200.0)),
    "milk": _liquid((1.35, 1.35), ((0.95, 1.0), (0.93, 1.0), (0.85, 0.95)), (0.5, 3.0), (300.0, 1000.0)),
    "oil": _liquid((1.46, 1.48), ((0.9, 1.0), (0.7, 0.9), (0.15, 0.4)), (5.0, 25.0)),
}


class Liquids(Strict):
    """Liquid in the vessels (docs/liquids.md): filled to a seeded share of the cavity, the surface
    horizontal in the world. User meshes only with `user_meshes` (their cavity is found from the mesh)."""

    probability: float = Field(0.0, ge=0, le=1, description="chance that a procedural vessel holds liquid")
    fill: UnitRange = Field((0.2, 0.9), description="share of the vessel's inner volume the liquid fills")
    types: dict[Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$")], LiquidType] = Field(
        LIQUID_TYPES, min_length=1, description=f"liquid types by weight (default: {', '.join(LIQUID_TYPES)})"
    )
    user_meshes: bool = Field(
        False,
        description="also fill user meshes whose inside can hold liquid (found from the mesh; one without "
        "is recorded in scene.dropped with its path)",
    )
    bubbles: Annotated[IntRange, _bounded(0, 400)] = Field(
        (0, 0), description="air bubbles in each liquid, most clinging to the glass (a fizzy drink; 0: none)"
    )
    bubble_radius: Annotated[Range, _bounded(1e-4, 0.01)] = Field(
        (0.0003, 0.0015), description="bubble radius in metres"
    )

    @field_validator("types")
    @classmethod
    def _some_weight(cls, v):
        return _weighted(v, "type")


CONTENT_KINDS = ("pill", "bean", "pebble", "spoon")


class ContentKind(Strict):
    """One kind of solid content: its chance, the size of a piece and how many go into one vessel."""

    weight: float = Field(1.0, ge=0, le=1e6, description="relative chance of this kind")
    size: _positive_up_to(0.5) = Field(
        (0.008, 0.02), description="a piece's longest side in metres (a spoon: its length)"
    )
    count: Annotated[IntRange, _bounded(1, 64)] = Field((3, 12), description="pieces dropped into one vessel")


CONTENT_DEFAULTS = {
    "pill": ContentKind(weight=1.0, size=(0.01, 0.02), count=(4, 16)),
    "bean": ContentKind(weight=1.0, size=(0.008, 0.016), count=(8, 30)),
    "pebble": ContentKind(weight=1.0, size=(0.01, 0.03), count=(3, 10)),
    "spoon": ContentKind(weight=0.5, size=(0.12, 0.18), count=(1, 1)),
}


class Contents(Strict):
    """Solid contents of the procedural vessels (docs/liquids.md): pills, beans, pebbles or a spoon,
    dropped into the vessel with physics after it settled; liquid fills the space around them."""

    probability: float = Field(0.0, ge=0, le=1, description="chance that a procedural vessel holds solid contents")
    kinds: dict[Literal[CONTENT_KINDS], ContentKind] = Field(
        CONTENT_DEFAULTS, min_length=1, description=f"content kinds by weight, from {list(CONTENT_KINDS)}"
    )
    max_seconds: float = Field(3.0, gt=0, le=30, description="simulated seconds the pieces may take to settle")

    @field_validator("kinds", mode="before")
    @classmethod
    def _kind_defaults(cls, v):
        """A kind's omitted fields keep that kind's defaults (`spoon: {weight: 2}` stays spoon-sized)."""
        if not isinstance(v, dict):
            return v
        return {
            name: {**CONTENT_DEFAULTS[name].model_dump(), **given}
            if name in CONTENT_DEFAULTS and isinstance(given, dict)
            else given
            for name, given in v.items()
        }

    @field_validator("kinds")
    @classmethod
    def _some_weight(cls, v):
        return _weighted(v, "kind")
