"""What stands on the table: the transparent vessels (`transparent:`, `TransparentObjects`,
with its material classes `TransparentClass`), the uniform metal of their opaque twin
(`opaque_target:`, `OpaqueTarget`) and the opaque distractors (`distractors:`, `Distractors`). The
names the later stages build on are declared here: the procedural vessel kinds and their opaque
parts (`VESSEL_KINDS`, `OPAQUE_PARTS`, which generator.scene builds) and the distractor
primitives (`PRIMITIVES`), which the exports and the asset listing name too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from generator.recipe.base import (
    RGB,
    CountRange,
    FieldProblem,
    Range,
    Strict,
    UnitRange,
    _bounded,
    _positive_up_to,
)

# procedural vessel kinds and their opaque decorations (built by generator.scene.objects.vessels)
VESSEL_KINDS: tuple[str, ...] = (
    "bottle",
    "cup",
    "wine_glass",
    "beaker",
    "flask",
    "bowl",
    "vase",
    "jar",
)
OPAQUE_PARTS = ("cap", "label", "base", "block")


class TransparentClass(Strict):
    """One family of transparent materials of the vessel itself (glass, plastic...)."""

    weight: float = Field(1.0, gt=0, le=1e6, description="relative probability of this class")
    ior: Annotated[Range, _bounded(1.0, 3.0)] = Field((1.45, 1.55), description="index of refraction")
    transmission: UnitRange = Field((0.95, 1.0), description="Principled transmission weight")
    roughness: UnitRange = Field((0.0, 0.05), description="surface roughness")
    tint_saturation: UnitRange = Field((0.0, 0.25), description="saturation of the colour tint (0 = clear)")
    absorption_density: Annotated[Range, _bounded(0.0, 1e4)] = Field(
        (0.0, 0.0), description="volume absorption density (1/m) using the tint colour"
    )


def _default_classes() -> dict[str, TransparentClass]:
    return {
        "glass": TransparentClass(weight=0.6, ior=(1.45, 1.55)),
        "plastic": TransparentClass(weight=0.4, ior=(1.49, 1.59), roughness=(0.0, 0.15)),
    }


class TransparentObjects(Strict):
    count: CountRange = Field((1, 3), description="number of transparent objects per scene")
    kinds: list[str] = Field(list(VESSEL_KINDS), description=f"procedural vessel kinds, from {list(VESSEL_KINDS)}")
    mesh_folders: list[Path] = Field(
        [], description="folders of user meshes (OBJ/PLY/STL/GLB/glTF), relative to the recipe"
    )
    user_mesh_probability: float = Field(
        0.0, ge=0, le=1, description="probability an object is a user mesh instead of a vessel"
    )
    height: Annotated[Range, _bounded(0.03, 1.0)] = Field(
        (0.08, 0.25),
        description="vessel height / user-mesh largest extent in metres (smaller vessels cannot be "
        "built; a 1 m thin-walled vessel takes seconds)",
    )
    wall_thickness: _positive_up_to(0.02) = Field((0.002, 0.005), description="vessel wall thickness in metres")
    decorations: dict[str, float] = Field(
        {"cap": 0.4, "label": 0.3, "base": 0.1, "block": 0.3},
        description=f"probability of each opaque part {list(OPAQUE_PARTS)} (mixed materials; holes in mask_tr)",
    )
    classes: dict[str, TransparentClass] = Field(
        default_factory=_default_classes, description="transparent material classes, drawn by weight"
    )
    lying_probability: float = Field(0.15, ge=0, le=1, description="probability a vessel lies on its side")

    @field_validator("kinds")
    @classmethod
    def _kinds(cls, v):
        bad = [k for k in v if k not in VESSEL_KINDS]
        if bad:
            raise ValueError(f"unknown kinds {bad}; allowed: {list(VESSEL_KINDS)}")
        return v

    @field_validator("decorations")
    @classmethod
    def _decorations(cls, v):
        for k, p in v.items():
            if k not in OPAQUE_PARTS:
                raise ValueError(f"unknown decoration {k!r}; allowed: {list(OPAQUE_PARTS)}")
            if not 0 <= p <= 1:
                raise ValueError(f"probability of {k!r} must lie in [0, 1], got {p}")
        return v

    @field_validator("classes")
    @classmethod
    def _classes(cls, v):
        if not v:
            raise ValueError("at least one transparent material class is required")
        return v

    @model_validator(mode="after")
    def _sources(self):
        if not self.kinds and not (self.mesh_folders and self.user_mesh_probability > 0):
            raise ValueError("no object source: give `kinds` or `mesh_folders` with user_mesh_probability > 0")
        return self


class OpaqueTarget(Strict):
    """The uniform metallic BSDF of the opaque twin (OpacifyDepth §3.2: "a stable target domain")."""

    color: RGB = Field((0.8, 0.8, 0.8), description="metal base colour (linear RGB)")
    roughness: float = Field(0.25, ge=0, le=1, description="metal roughness")


PRIMITIVES = ("box", "cylinder", "sphere", "cone", "torus")


class Distractors(Strict):
    count: CountRange = Field((0, 2), description="opaque distractor primitives per scene")
    size: Annotated[Range, _bounded(0.005, 2.0)] = Field((0.03, 0.10), description="largest extent in metres")
    shapes: list[Literal[PRIMITIVES + VESSEL_KINDS]] = Field(
        ["box", "cylinder", "sphere", "cone", "torus"],
        description="primitive shapes, or vessel kinds for opaque (e.g. painted plastic) vessels",
    )
    roughness: UnitRange = Field((0.2, 0.9), description="roughness of their diffuse/glossy materials")
    metallic_probability: float = Field(0.2, ge=0, le=1, description="probability a distractor is metallic")

    @model_validator(mode="after")
    def _shapes(self):
        if not self.shapes and self.count[1] > 0:
            raise FieldProblem("shapes", self.shapes, "at least one shape is required when count can be > 0")
        return self
