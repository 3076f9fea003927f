"""The scene under water (`underwater:`, `Underwater`): the kinds of water a scene draws from
(`WaterType`, homogeneous media with per-channel absorption and scattering, `Coefficients`), the
caustics light under the surface (`CausticsLight`), the water's refractive index and the camera's
housing (a flat port, or none).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator

from generator.recipe.base import NonNegRange, Range, Strict, _bounded, _positive_up_to

Coefficients = tuple[
    Annotated[float, Field(ge=0, le=1000)],
    Annotated[float, Field(ge=0, le=1000)],
    Annotated[float, Field(ge=0, le=1000)],
]


class WaterType(Strict):
    """One kind of water: a homogeneous medium with per-channel coefficients (linear RGB, 1/m)."""

    weight: float = Field(1.0, ge=0, le=1e6, description="relative weight among the water types")
    absorption: Coefficients = Field((0.35, 0.06, 0.03), description="absorption coefficient per channel (1/m)")
    scattering: Coefficients = Field(
        (0.02, 0.02, 0.02), description="scattering coefficient per channel at turbidity 1 (1/m)"
    )
    turbidity: Annotated[Range, _bounded(0.0, 100.0)] = Field(
        (1.0, 1.0), description="scattering multiplier, sampled per scene"
    )
    anisotropy: float = Field(
        0.85, ge=-0.99, le=0.99, description="Henyey-Greenstein g of the scattering (forward > 0)"
    )


def _default_waters() -> dict[str, WaterType]:
    return {  # clear chlorinated pool; green-brown lake (dissolved organics absorb blue, silt scatters)
        "pool": WaterType(absorption=(0.35, 0.06, 0.03), scattering=(0.02, 0.02, 0.025), turbidity=(0.5, 2.0)),
        "lake": WaterType(absorption=(0.45, 0.15, 0.3), scattering=(0.15, 0.18, 0.16), turbidity=(0.5, 2.0)),
    }


class CausticsLight(Strict):
    """A spot light under the water surface projecting a caustic web (a Voronoi edge pattern)."""

    probability: float = Field(0.5, ge=0, le=1, description="chance that a scene has the caustics light")
    power_w: _positive_up_to(1e6) = Field((300.0, 1000.0), description="spot light power in watts")
    cell_m: _positive_up_to(10.0) = Field((0.08, 0.3), description="size of the caustic cells on the table (metres)")
    sharpness: _positive_up_to(1000.0) = Field((8.0, 16.0), description="thinness of the bright caustic lines")


class Underwater(Strict):
    """The scene under water: a water volume around scene and camera, optional caustics, and the
    camera in a flat-port housing (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations").
    Off by default."""

    enabled: bool = Field(False, description="put scene and camera under water")
    waters: dict[str, WaterType] = Field(
        default_factory=_default_waters, description="water types to sample from, by name"
    )
    ior: float = Field(1.333, ge=1.0, le=2.0, description="refractive index of the water")
    depth_above_camera_m: NonNegRange = Field(
        (0.3, 2.0), description="water surface height above the highest possible camera"
    )
    caustics: CausticsLight = CausticsLight()
    housing: Literal["flat_port", "none"] = Field(
        "flat_port",
        description="flat_port = camera in air behind a flat port (refraction at the port); "
        "none = camera directly in the water (an ideal in-water pinhole)",
    )

    @field_validator("waters")
    @classmethod
    def _waters(cls, v):
        if not v or sum(w.weight for w in v.values()) <= 0:
            raise ValueError("at least one water type with weight > 0 is required")
        return v
