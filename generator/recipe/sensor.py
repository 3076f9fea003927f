"""The sensors besides the RGB camera: Mitsuba's polarized renders (`polarization:`,
`Polarization`) and the simulated raw depth camera (`sensor_depth:`, `SensorDepth`, with its rule
for transparent surfaces `TransparentResponse` and its active-stereo model `StereoSettings`). A
depth camera's error model is a `SensorProfile`; the built-in profiles, `SENSOR_PROFILES`, are data:
sensor_profiles.toml beside this module (package data of the wheel), read and validated into
`SensorProfile`s when this module is imported, so a bad file fails the import with a `RecipeError`
that names the profile and field. The depth models themselves are generator.labels.sensor_depth.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from generator.recipe.base import RecipeError, Strict, UnitRange


class Polarization(Strict):
    """Mitsuba 3 polarized renders of the same scene (when `outputs` has `stokes`)."""

    spectral: bool = Field(False, description="colour (RGB) Stokes images; false = monochrome polarization camera")
    samples: int = Field(64, ge=1, le=65536, description="Mitsuba samples per pixel")
    max_depth: int = Field(12, ge=1, le=1024, description="path length (glass needs many bounces)")
    variant: Literal["auto", "llvm", "scalar", "cuda"] = Field(
        "auto", description="Mitsuba backend: auto = cuda (device gpu) > llvm (libLLVM >= 16) > scalar"
    )
    mosaic: bool = Field(False, description="also store `pol_raw.exr`, the 2x2 polarizer-array sensor frame")


# -- raw sensor depth (`outputs: [..., depth_raw]`; the models themselves are generator.labels.sensor_depth) --
class SensorProfile(Strict):
    """A depth camera's error model (distances in metres)."""

    name: str = Field(description="profile name")
    description: str = Field("", description="what the profile imitates")
    depth_unit_m: float = Field(0.001, gt=0, description="size of one count of the 16-bit output (0.001 = millimetres)")
    min_depth_m: float = Field(0.28, ge=0, description="nearest returned depth; closer returns 0")
    max_depth_m: float = Field(10.0, gt=0, description="farthest returned depth; farther returns 0")
    noise_a: float = Field(0.0, ge=0, description="σ(z) = a·z² + b: quadratic term (1/m), stereo error grows with z²")
    noise_b: float = Field(0.0, ge=0, description="σ(z) = a·z² + b: constant term (m)")
    baseline_m: float = Field(
        0.0, ge=0, description="stereo baseline; 0 = not a stereo sensor (no disparity quantization)"
    )
    native_width: int = Field(
        1280,
        ge=1,
        description="sensor's native depth width in pixels: the render's focal length is "
        "rescaled to it for disparity quantization, f_native = fx · native_width / width",
    )
    subpixel: float = Field(0.0, ge=0, description="disparity quantization step in native pixels (0 = none)")
    edge_dropout: float = Field(0.0, ge=0, le=1, description="probability a pixel near a depth discontinuity returns 0")
    edge_width_px: int = Field(1, ge=0, le=64, description="half-width of the band around discontinuities")
    edge_threshold: float = Field(
        0.05, gt=0, description="relative depth jump |Δz|/z between neighbours that is a discontinuity"
    )
    hole_density: float = Field(0.0, ge=0, le=1, description="per-pixel probability of a speckle-hole seed")
    hole_radius_px: int = Field(1, ge=0, le=64, description="radius of a speckle hole")

    @model_validator(mode="after")
    def _range(self):
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError("min_depth_m must be < max_depth_m")
        return self

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Std-dev (m) of the depth noise at depth z (m)."""
        return self.noise_a * np.square(z) + self.noise_b

    def quantization_error(self, z: np.ndarray, fx: float, width: int) -> np.ndarray:
        """Largest depth change (m) disparity quantization makes at depth z: z²/(f·B) · step/2."""
        if self.baseline_m <= 0 or self.subpixel <= 0:
            return np.zeros_like(np.asarray(z, float))
        f = fx * self.native_width / width
        return np.square(z) / (f * self.baseline_m) * self.subpixel / 2 * 1.01 + 1e-12


def _load_profiles(text: str, source: str) -> dict[str, SensorProfile]:
    """The profiles of a TOML text: one table per profile, its key the profile's name, its keys
    `SensorProfile` fields (omitted ones take the defaults), in the file's order."""
    profiles: dict[str, SensorProfile] = {}
    problems: list[tuple[str, object, str]] = []
    for name, fields in tomllib.loads(text).items():
        if not isinstance(fields, dict) or "name" in fields:
            problems.append((name, fields, "a table of SensorProfile fields (its key is the profile's name)"))
            continue
        try:
            profiles[name] = SensorProfile.model_validate({"name": name, **fields})
        except ValidationError as err:
            problems += [
                (".".join(map(str, (name, *e["loc"]))), e.get("input"), e["msg"].removeprefix("Value error, "))
                for e in err.errors()
            ]
    if problems:
        raise RecipeError(source, problems)
    return profiles


PROFILES_FILE = "sensor_profiles.toml"
SENSOR_PROFILES: dict[str, SensorProfile] = _load_profiles(
    resources.files(__package__).joinpath(PROFILES_FILE).read_text(encoding="utf-8"), PROFILES_FILE
)


class TransparentResponse(Strict):
    """What the sensor returns on transparent surfaces (rule model); probabilities sum to 1."""

    missing: float = Field(0.6, ge=0, le=1, description="probability a region returns nothing (0)")
    behind: float = Field(
        0.4, ge=0, le=1, description="probability a region returns the depth of what lies behind the glass"
    )
    surface: float = Field(
        0.0, ge=0, le=1, description="probability a region returns the glass surface itself (frosted / dirty glass)"
    )
    region_px: int = Field(
        24,
        ge=1,
        le=4096,
        description="typical side (px) of a region: an object's transparent pixels are "
        "split into random Voronoi cells of about region_px² pixels",
    )
    object_uniform: float = Field(
        0.3, ge=0, le=1, description="probability that all regions of an object share one outcome"
    )
    far_side: float = Field(
        0.7,
        ge=0,
        le=1,
        description="probability a `behind` region's return comes from the glass' far side (its back wall "
        "along the ray) rather than the first opaque surface behind the glass",
    )
    mix: UnitRange = Field(
        (0.3, 1.0),
        description="where a `behind` return lands between the front surface (0) and that target (1), "
        "drawn per region: a mixed return of the surfaces along the ray",
    )

    @model_validator(mode="after")
    def _sum(self):
        if abs(self.missing + self.behind + self.surface - 1.0) > 1e-6:
            raise ValueError("missing + behind + surface must sum to 1")
        return self


class StereoSettings(Strict):
    """Active-stereo model: IR pair rendered with a projected dot pattern, then OpenCV SGBM."""

    baseline_m: float | None = Field(
        None, gt=0, le=1, description="left-right IR baseline; default: the profile's (D435 50 mm)"
    )
    pattern_density: float = Field(0.12, gt=0, le=1, description="fraction of projector pixels that are dots")
    pattern_dot_px: float = Field(1.0, gt=0, le=16, description="dot radius in projector pixels")
    pattern_size: int | None = Field(
        None,
        ge=64,
        le=8192,
        description="projector pattern texture side in pixels (default: about one projector pixel per camera pixel)",
    )
    ambient: float = Field(
        0.05,
        ge=0,
        le=1,
        description="IR ambient light during the IR renders: a uniform sky at this fraction of a projector dot's "
        "irradiance at 1 m (the HDR is swapped out); other lights are scaled by it",
    )
    projector_strength: float = Field(
        20.0, gt=0, le=1e6, description="projector spot-light power in W (the dot pattern needs contrast)"
    )
    samples: int = Field(16, ge=1, le=4096, description="Cycles samples of each IR render (no denoising)")
    block_size: int = Field(5, ge=1, le=31, description="SGBM matching block size (odd)")
    uniqueness: int = Field(
        25,
        ge=0,
        le=100,
        description="SGBM uniqueness ratio (%): a RealSense-like second-peak test (rejects glass' ambiguous matches)",
    )
    speckle_window: int = Field(100, ge=0, le=10000, description="SGBM speckle filter window (0 = off)")
    speckle_range: int = Field(2, ge=0, le=1000, description="SGBM speckle filter max disparity variation")

    @field_validator("block_size")
    @classmethod
    def _odd(cls, v):
        if v % 2 == 0:
            raise ValueError("block_size must be odd")
        return v


class SensorDepth(Strict):
    """Simulated raw sensor depth (`depth_raw.png`, uint16 mm, 0 = invalid)."""

    model: Literal["rule", "stereo"] = Field(
        "rule",
        description="rule = fast rule-based (ClearGrasp/TransCG style); "
        "stereo = rendered IR pair + OpenCV semi-global matching",
    )
    profile: str = Field("realsense_d435", description=f"sensor profile, from {sorted(SENSOR_PROFILES)}")
    transparent: TransparentResponse = TransparentResponse()
    stereo: StereoSettings = StereoSettings()

    @field_validator("profile")
    @classmethod
    def _profile(cls, v):
        if v not in SENSOR_PROFILES:
            raise ValueError(f"unknown sensor profile; allowed: {sorted(SENSOR_PROFILES)}")
        return v

    @property
    def sensor(self) -> SensorProfile:
        return SENSOR_PROFILES[self.profile]


_DEFAULT_PROFILE = SensorDepth.model_fields["profile"].default
if _DEFAULT_PROFILE not in SENSOR_PROFILES:  # pydantic does not validate a default: a missing one fails here
    raise RecipeError(
        PROFILES_FILE, [("<file>", sorted(SENSOR_PROFILES), f"profiles that include the default {_DEFAULT_PROFILE!r}")]
    )
