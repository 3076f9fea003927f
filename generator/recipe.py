"""Dataset recipes: a validated YAML file of parameters and distributions (no code, no graph).

Every field is declared once here; docs/recipe-reference.md is generated from these models. This is
the bottom layer: it imports nothing from `generator`, so the names the later stages build on (the
vessel kinds, the sensor profiles) are declared here too. One module on purpose: it is declarations,
one section model after another, which the generated reference mirrors field by field.
"""

from __future__ import annotations

import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

# procedural vessel kinds and their opaque decorations (built by generator.scene.vessels)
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


class RecipeError(ValueError):
    """An invalid recipe. `problems` lists (field path, value, what is allowed)."""

    def __init__(self, source: str, problems: list[tuple[str, Any, str]]):
        self.source = source
        self.problems = problems
        lines = [f"invalid recipe {source}:"]
        lines += [f"  {path}: {_short_repr(value)}: {allowed}" for path, value, allowed in problems]
        super().__init__("\n".join(lines))


def _short_repr(value: Any, limit: int = 200) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _as_range(value: Any) -> Any:
    """A range is `[min, max]`; a bare number means the fixed value `[v, v]`."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (value, value)
    return value


def _check_range(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if lo > hi:
        raise ValueError(f"min must be <= max, got [{lo}, {hi}]")
    return value


def _bounded(lo: float | None, hi: float | None, exclusive_low: bool = False):
    def check(value):
        low_ok = lo is None or (value[0] > lo if exclusive_low else value[0] >= lo)
        if not low_ok or (hi is not None and value[1] > hi):
            raise ValueError(
                f"must lie in {'(' if exclusive_low else '['}{lo if lo is not None else '-inf'}, "
                f"{hi if hi is not None else 'inf'}]"
            )
        return value

    check.limits, check.exclusive_low = (lo, hi), exclusive_low  # read by docgen
    return AfterValidator(check)


Range = Annotated[tuple[float, float], BeforeValidator(_as_range), AfterValidator(_check_range)]
IntRange = Annotated[tuple[int, int], BeforeValidator(_as_range), AfterValidator(_check_range)]
NonNegRange = Annotated[Range, _bounded(0.0, None)]
UnitRange = Annotated[Range, _bounded(0.0, 1.0)]
CountRange = Annotated[IntRange, _bounded(0, 32)]


def _positive_up_to(hi: float):
    """A range in (0, hi]: every float range has an upper limit, so no product of recipe numbers
    (K, poses, light power) can overflow to inf."""
    return Annotated[Range, _bounded(0.0, hi, exclusive_low=True)]


RGB = tuple[
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
]


class Strict(BaseModel):
    # allow_inf_nan=False: every float (in tuples, lists and mappings too) must be finite
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_boolean_numbers(cls, data: Any) -> Any:
        """pydantic reads `true` as 1 in an int or float field, so `seed: true` would be seed 1: a
        boolean is refused wherever a number is meant, in every model, tuple, list and mapping."""
        for name, value in data.items() if isinstance(data, dict) else ():
            field = cls.model_fields.get(name) if isinstance(name, str) else None
            found = _boolean_as_number(field.annotation, value, (name,)) if field else None
            if found:
                path, boolean, meant = found
                raise FieldProblem(".".join(map(str, path)), boolean, f"{meant}, not a boolean")
        return data


def _boolean_as_number(annotation: Any, value: Any, path: tuple) -> tuple[tuple, bool, str] | None:
    """(path, boolean, what is meant) of the first boolean in `value` that `annotation` would read
    as a number; nested models are left to their own check."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Annotated:
        return _boolean_as_number(args[0], value, path)
    if origin in (typing.Union, types.UnionType):
        if isinstance(value, bool) and bool in args:
            return None
        return next((f for f in (_boolean_as_number(a, value, path) for a in args) if f), None)
    if isinstance(value, bool):
        meant = "an integer" if annotation is int else "a number" if annotation is float else None
        return (path, value, meant) if meant else None
    if origin in (tuple, list) and isinstance(value, (list, tuple)):
        members = args[:1] * len(value) if origin is list or args[-1:] == (Ellipsis,) else args
        found = (_boolean_as_number(a, v, (*path, i)) for i, (a, v) in enumerate(zip(members, value, strict=False)))
        return next((f for f in found if f), None)
    if origin is dict and isinstance(value, dict) and len(args) == 2:
        found = (_boolean_as_number(args[1], v, (*path, k)) for k, v in value.items())
        return next((f for f in found if f), None)
    return None


class FieldProblem(ValueError):
    """Raised by a model validator about one of its fields, so the error path names that field."""

    def __init__(self, field: str, value: Any, message: str):
        super().__init__(message)
        self.field, self.value = field, value


DENOISE_PREFILTERS = ("none", "fast", "accurate")
DENOISE_QUALITIES = ("high", "balanced", "fast")


class LightPaths(Strict):
    """Cycles light-path limits of one image of the pair."""

    max_bounces: int = Field(12, ge=0, le=1024, description="total bounces")
    diffuse_bounces: int = Field(4, ge=0, le=1024, description="diffuse bounces")
    glossy_bounces: int = Field(8, ge=0, le=1024, description="glossy bounces (metal reflects metal)")
    transmission_bounces: int = Field(12, ge=0, le=1024, description="transmission bounces")
    transparent_bounces: int = Field(12, ge=0, le=1024, description="transparent (alpha) bounces")


class Quality(Strict):
    """How far Cycles samples each pixel and how it denoises (docs/scaling.md). The defaults are
    Blender's own, which every dataset before these settings was rendered with, but for the
    environment's importance map (measured by bench/bench_quality.py)."""

    noise_threshold: float | None = Field(
        0.01,
        gt=0,
        lt=1,
        description="adaptive sampling: a pixel stops once its noise is under this, after at most "
        "render.samples (null: every pixel takes render.samples); Cycles reads the noise before the "
        "exposure, so a dark scene (murky water) needs a lower one",
    )
    min_samples: int = Field(
        0, ge=0, le=65536, description="adaptive sampling: samples every pixel takes before it may stop (0: Cycles')"
    )
    denoise_prefilter: Literal[DENOISE_PREFILTERS] = Field(
        "accurate",
        description=f"OpenImageDenoise prefilter of the albedo / normal guides, from {list(DENOISE_PREFILTERS)}",
    )
    denoise_quality: Literal[DENOISE_QUALITIES] = Field(
        "high", description=f"OpenImageDenoise quality, from {list(DENOISE_QUALITIES)}"
    )
    opaque_light_paths: LightPaths | None = Field(
        None, description="light-path limits of the opaque twin (null: the transparent image's)"
    )
    opaque_samples: int | None = Field(
        None,
        ge=1,
        le=65536,
        description="the most a pixel of the opaque twin takes (null: render.samples). An opaque metal converges "
        "sooner than glass: its noise at the glass image's samples is far under the glass's",
    )
    opaque_noise_threshold: float | None = Field(
        None, gt=0, lt=1, description="the opaque twin's adaptive noise threshold (null: noise_threshold)"
    )
    opaque_denoise_prefilter: Literal[DENOISE_PREFILTERS] | None = Field(
        None,
        description="the opaque twin's denoiser prefilter (null: denoise_prefilter). A rough metal's albedo and "
        "normal guides are its first hit's, nearly noise-free, so `fast` loses little there",
    )
    environment_map: int | None = Field(
        1024,
        ge=64,
        le=16384,
        description="width of Cycles' importance map of the HDR (World > Sampling > Resolution). It is rebuilt "
        "for every render without persistent data and after every material swap: Blender's automatic size "
        "(null) costs ~1.3 s each time at the shipped 1024 x 512 HDRs, for the same glass noise",
    )


class RenderSettings(Strict):
    """Cycles settings shared by both images of the pair."""

    width: int = Field(320, ge=8, le=8192, description="image width in pixels")
    height: int = Field(240, ge=8, le=8192, description="image height in pixels")
    samples: int = Field(32, ge=1, le=65536, description="Cycles path-tracing samples per pixel")
    denoise: bool = Field(False, description="OpenImageDenoise on the RGB images (labels are never denoised)")
    max_bounces: int = Field(12, ge=1, le=1024, description="Cycles total light bounces")
    transmission_bounces: int = Field(12, ge=1, le=1024, description="Cycles transmission bounces (glass needs many)")
    caustics: bool = Field(False, description="reflective/refractive caustics (noisy; off like most datasets)")
    device: Literal["cpu", "gpu"] = Field("cpu", description="Cycles device; gpu falls back to cpu with a warning")
    threads: int = Field(0, ge=0, le=1024, description="CPU threads per worker (0 = all cores / workers)")
    linear_exr: bool = Field(False, description="also store linear `transparent.exr` / `opaque.exr`")
    filter_width: float = Field(
        1.5, ge=0.01, le=10.0, description="Cycles pixel filter width in pixels (Blackman-Harris; 1.5 = Blender's)"
    )
    quality: Quality = Field(Quality(), description="adaptive sampling, denoiser settings, the twin's light paths")

    @model_validator(mode="after")
    def _min_under_max(self):
        q = self.quality
        if q.min_samples > self.samples:
            raise FieldProblem(
                "quality.min_samples",
                q.min_samples,
                f"min_samples {q.min_samples} > samples {self.samples} (the most a pixel takes)",
            )
        if q.opaque_samples is not None and q.min_samples > q.opaque_samples:
            raise FieldProblem(
                "quality.opaque_samples",
                q.opaque_samples,
                f"opaque_samples {q.opaque_samples} < min_samples {q.min_samples} (the least a pixel takes)",
            )
        return self


class LensDistortion(Strict):
    """Lens model (OpenCV conventions). K stays the pinhole matrix of the model; images are rendered
    undistorted at a margin and warped (see docs/poses-and-lenses.md)."""

    model: Literal["none", "opencv", "fisheye"] = Field(
        "none", description="none = ideal pinhole; opencv = k1,k2,p1,p2[,k3[,k4,k5,k6]]; fisheye = equidistant k1..k4"
    )
    coeffs: list[Annotated[float, Field(ge=-1000, le=1000)]] = Field(
        [], description="coefficients in OpenCV's order (cv2.projectPoints / cv2.fisheye)"
    )

    @model_validator(mode="after")
    def _count(self):
        allowed = {"none": (0,), "opencv": (4, 5, 8), "fisheye": (4,)}[self.model]
        if len(self.coeffs) not in allowed:
            counts = " or ".join(map(str, allowed))
            raise FieldProblem(
                "coeffs", self.coeffs, f"model {self.model!r} takes {counts} coefficients, got {len(self.coeffs)}"
            )
        return self


TONE_CURVES = ("standard", "agx", "filmic")


class Exposure(Strict):
    """Auto-exposure like a camera's (docs/camera.md): one scale per sample, metered on the linear
    transparent image and applied to both images of the pair. Exposures are in stops, as Blender's
    Film > Exposure: the linear image is multiplied by 2**ev."""

    mode: Literal["auto", "fixed"] = Field(
        "auto", description="auto = meter every sample; fixed = the same `ev` for every sample (no metering)"
    )
    key: float = Field(
        0.18, gt=0.001, le=1.0, description="target geometric-mean luminance after exposure (0.18 = middle grey)"
    )
    highlight_percentile: float = Field(
        99.5, ge=50.0, le=100.0, description="percentile of the brightest channel kept at or below highlight_max"
    )
    highlight_max: float | None = Field(
        None,
        gt=0.01,
        le=64.0,
        description="linear value that percentile may reach (null = 98 % of the tone curve's white; standard 0.976)",
    )
    ev_offset: Annotated[Range, _bounded(-10.0, 10.0)] = Field(
        (0.0, 0.0), description="seeded exposure compensation in stops, drawn per sample (highlight protection wins)"
    )
    ev_limits: Annotated[Range, _bounded(-30.0, 30.0)] = Field(
        (-16.0, 16.0), description="range of the metered exposure in stops (the camera's auto-exposure range)"
    )
    ev: float = Field(0.0, ge=-30.0, le=30.0, description="exposure in stops when mode is fixed")


class SensorNoise(Strict):
    """Shot + read noise on the exposed linear image (a Poisson-Gaussian model in electrons)."""

    enabled: bool = Field(False, description="add shot and read noise before the tone curve")
    full_well_e: Annotated[Range, _bounded(10.0, 1e6)] = Field(
        (4000.0, 12000.0), description="electrons at linear 1.0 after exposure (1 / gain), drawn per sample"
    )
    read_noise_e: Annotated[Range, _bounded(0.0, 1e4)] = Field(
        (1.5, 4.0), description="read noise std-dev in electrons, drawn per sample"
    )
    independent: bool = Field(
        False, description="draw the noise of the two images independently (default: one noise field for both)"
    )


class CameraSensor(Strict):
    """The imaging sensor between the exposed linear light and the 8-bit image; all off by default."""

    white_balance_error: float = Field(
        0.0, ge=0.0, le=2.0, description="std-dev in stops of the seeded red and blue gains (0 = perfect white balance)"
    )
    vignetting: UnitRange = Field((0.0, 0.0), description="share of light lost in the image corners, drawn per sample")
    noise: SensorNoise = SensorNoise()
    jpeg_quality: int | None = Field(
        None, ge=1, le=100, description="JPEG-compress the 8-bit images at this quality (stored losslessly as PNG)"
    )


class Framing(Strict):
    """Camera distance set by the objects' bounding sphere (`fill`); views showing too little redrawn. All off."""

    fill: Annotated[Range, _bounded(0.01, 1.0)] | None = Field(
        None, description="image-height share spanned by the objects' bounding sphere, drawn per view (null = off)"
    )
    min_visible: float = Field(
        0.0, ge=0.0, le=1.0, description="share of the transparent objects' surface points inside the image"
    )
    min_markers: int = Field(0, ge=0, le=4096, description="marker recipes: markers fully inside the image")
    max_redraws: int = Field(20, ge=0, le=1000, description="redraws of a view that misses a minimum, then kept")


class CameraSettings(Strict):
    """Camera on a spherical cap around the object group, looking at it with jitter."""

    focal_mm: Annotated[Range, _bounded(1.0, 5000.0)] = Field((35.0, 35.0), description="lens focal length in mm")
    sensor_width_mm: float = Field(
        36.0, ge=1, le=200, description="sensor width in mm; Blender sensor fit AUTO maps it to the larger image side"
    )
    distance: Annotated[Range, _bounded(0.05, 100.0)] = Field(
        (0.6, 1.0), description="distance from the look-at point in metres"
    )
    elevation_deg: Annotated[Range, _bounded(0.0, 89.9)] = Field(
        (25.0, 60.0), description="elevation above the table plane in degrees"
    )
    azimuth_deg: Annotated[Range, _bounded(-720.0, 720.0)] = Field(
        (0.0, 360.0), description="azimuth around the look-at point in degrees"
    )
    look_at_jitter: float = Field(0.02, ge=0, le=1, description="std-dev (m) of look-at point jitter")
    distortion: LensDistortion = Field(LensDistortion(), description="lens distortion model")
    framing: Framing = Framing()
    exposure: Exposure = Exposure()
    tone: Literal[TONE_CURVES] = Field(
        "standard", description=f"view transform to 8 bits, from {list(TONE_CURVES)} (Blender's views of the names)"
    )
    sensor: CameraSensor = Field(CameraSensor(), description="white balance, vignetting, noise, JPEG (all off)")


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


# cv2.aruco predefined dictionaries -> number of markers (ids 0..n-1); tests check it against cv2
ARUCO_SIZES = {f"DICT_{b}X{b}_{n}": n for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)} | {
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_APRILTAG_16h5": 30,
    "DICT_APRILTAG_25h9": 35,
    "DICT_APRILTAG_36h10": 2320,
    "DICT_APRILTAG_36h11": 587,
    "DICT_ARUCO_MIP_36h12": 250,
}
ARUCO_DICTIONARIES = tuple(ARUCO_SIZES)


class Markers(Strict):
    """An ArUco pose plate on the table; the objects stand on it
    (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.1 Data Acquisition Pipeline)."""

    enabled: bool = Field(False, description="put the marker plate in every scene")
    dictionary: Literal[ARUCO_DICTIONARIES] = Field("DICT_5X5_100", description="cv2.aruco predefined dictionary")
    size_m: float = Field(0.05, gt=0.001, le=2.0, description="marker side (black border included) in metres")
    spacing_m: float = Field(0.01, ge=0, le=2.0, description="gap between neighbouring markers in metres")
    margin_m: float = Field(0.01, ge=0, le=2.0, description="white plate border around the marker grid in metres")
    rows: int = Field(4, ge=1, le=64, description="marker grid rows")
    cols: int = Field(4, ge=1, le=64, description="marker grid columns")
    layout: Literal["border", "grid"] = Field(
        "border", description="border = markers on the grid's outer ring, objects inside it; grid = every cell"
    )
    ids: list[Annotated[int, Field(ge=0)]] = Field(
        [],
        description="marker ids, row by row (default 0, 1, 2...); each must be in the "
        "dictionary (DICT_5X5_100: 0..99), as must the default ids of all used cells",
    )
    count: int | None = Field(None, ge=1, le=4096, description="use only the first `count` marker cells")
    thickness_m: float = Field(0.006, gt=0, le=0.5, description="plate thickness in metres")
    yaw_deg: Annotated[Range, _bounded(-720.0, 720.0)] = Field((0.0, 360.0), description="plate rotation about world Z")
    pixels_per_bit: int = Field(12, ge=1, le=256, description="texture pixels per marker bit")

    @model_validator(mode="after")
    def _ids(self):
        cells = self.rows * self.cols
        if self.layout == "border" and self.rows > 2 and self.cols > 2:
            cells -= (self.rows - 2) * (self.cols - 2)
        if self.count is not None and self.count > cells:
            raise FieldProblem("count", self.count, f"count {self.count} > {cells} marker cells")
        if self.ids and len(self.ids) > cells:
            raise FieldProblem("ids", self.ids, f"{len(self.ids)} ids for {cells} marker cells")
        if len(set(self.ids)) != len(self.ids):
            raise FieldProblem("ids", self.ids, "marker ids must be distinct")
        size = ARUCO_SIZES[self.dictionary]
        if self.ids and max(self.ids) >= size:
            raise FieldProblem(
                "ids", self.ids, f"marker id {max(self.ids)} is not in {self.dictionary} (ids 0..{size - 1})"
            )
        used = min(cells, self.count or cells)
        if not self.ids and used > size:
            raise FieldProblem(
                "dictionary",
                self.dictionary,
                f"{used} marker cells ({self.rows} x {self.cols} {self.layout}) need ids "
                f"0..{used - 1}, but {self.dictionary} has {size} markers: choose a larger "
                "dictionary, fewer rows/cols, or set count",
            )
        return self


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


# the recipe key stays `augment:` (shipped recipes use it); the class says which augmentation it is
class Inpainting(Strict):
    """Inpainting augmentation (`outputs: [..., augmented]`): the marker plate is inpainted away and
    the objects are blended back (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF
    Annotations", §2.4 Inpainting)."""

    inpainter: str = Field(
        "telea",
        pattern=r"^(telea|ns|[A-Za-z_][\w.]*:[A-Za-z_]\w*)$",
        description="telea / ns (OpenCV) or a hook 'package.module:function' called as "
        "function(image_rgb_uint8, mask_bool) -> image_rgb_uint8 (e.g. a diffusion inpainter). "
        "A hook executes user code: its module is imported (by `validate` and `run`) when "
        "`outputs` has augmented, so a recipe that names one is code-bearing - run only "
        "recipes you trust. It must be an installed, non-standard-library module and a Python "
        "function taking (image, mask)",
    )
    radius_px: float = Field(5.0, gt=0, le=100, description="OpenCV inpainting radius in pixels")
    grow_px: int = Field(2, ge=0, le=50, description="widen the inpainted hole over anti-aliased edges (pixels)")
    feather_px: float = Field(1.0, ge=0, le=20, description="blur of the blend-back alpha (pixels)")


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


SENSOR_PROFILES: dict[str, SensorProfile] = {
    p.name: p
    for p in (
        SensorProfile(
            name="realsense_d435",
            description="Intel RealSense D435 active IR stereo at 1280x720 (TransCG camera 1): 50 mm baseline, "
            "RMS subpixel ~0.08 px -> σ ≈ 2.5 mm at 1 m, 1/32 px disparity steps, min-Z 0.28 m",
            min_depth_m=0.28,
            max_depth_m=10.0,
            noise_a=0.0025,
            noise_b=0.0,
            baseline_m=0.050,
            native_width=1280,
            subpixel=1 / 32,
            edge_dropout=0.5,
            edge_width_px=1,
            edge_threshold=0.05,
            hole_density=0.0008,
            hole_radius_px=2,
        ),
        SensorProfile(
            name="realsense_d415",
            description="Intel RealSense D415 active IR stereo at 1280x720: 55 mm baseline, narrower FOV, min-Z 0.16 m",
            min_depth_m=0.16,
            max_depth_m=10.0,
            noise_a=0.0016,
            noise_b=0.0,
            baseline_m=0.055,
            native_width=1280,
            subpixel=1 / 32,
            edge_dropout=0.4,
            edge_width_px=1,
            edge_threshold=0.05,
            hole_density=0.0005,
            hole_radius_px=2,
        ),
        SensorProfile(
            name="realsense_l515",
            description="Intel RealSense L515 LiDAR (TransCG camera 2): ToF-like, σ ≈ 2-3 mm nearly independent of z, "
            "no disparity quantization, flying pixels at edges",
            min_depth_m=0.25,
            max_depth_m=9.0,
            noise_a=0.0005,
            noise_b=0.0015,
            baseline_m=0.0,
            native_width=1024,
            subpixel=0.0,
            edge_dropout=0.7,
            edge_width_px=1,
            edge_threshold=0.05,
            hole_density=0.0003,
            hole_radius_px=1,
        ),
        SensorProfile(
            name="ideal",
            description="no noise, no dropout: only the transparent-surface rule, the range and millimetre rounding",
            min_depth_m=0.0,
            max_depth_m=65.0,
        ),
    )
}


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


MAX_RECIPE_BYTES = 1 << 20  # a recipe is a page of settings; more is a mistake or an attack
MAX_YAML_NODES = 100_000  # values after alias expansion (an alias bomb expands to billions)


def load_recipe(path: str | Path) -> Recipe:
    """Load and validate a YAML recipe (safe loader: no object construction)."""
    path = Path(path)
    if not path.is_file():
        raise RecipeError(str(path), [("<file>", str(path), "an existing recipe file")])
    data = _parse_yaml(_read_text(path), str(path))
    return _validate({} if data is None else data, str(path), base_dir=path.parent)


def _read_text(path: Path) -> str:
    try:
        size = path.stat().st_size
        if size > MAX_RECIPE_BYTES:
            raise RecipeError(str(path), [("<file>", f"{size} bytes", f"a recipe of at most {MAX_RECIPE_BYTES} bytes")])
        raw = path.read_bytes()
    except OSError as err:
        raise RecipeError(str(path), [("<file>", str(path), f"a readable file ({err.strerror})")]) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise RecipeError(str(path), [("<file>", f"byte {raw[err.start]:#04x} on line {line}", "UTF-8 text")]) from None


def _parse_yaml(text: str, source: str) -> Any:
    """yaml.safe_load, but the node graph is measured (aliases expanded) before any object is built."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded_size(node, source)
        _check_plain(loader, node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
        what = " ".join(str(x) for x in (getattr(err, "context", None), getattr(err, "problem", None)) if x)
        raise RecipeError(source, [("<yaml>", where, f"valid YAML ({what or str(err).splitlines()[0]})")]) from None
    except RecursionError:
        raise RecipeError(source, [("<yaml>", "nesting", "values nested at most a few hundred levels deep")]) from None
    finally:
        loader.dispose()


def _check_expanded_size(root: yaml.Node, source: str) -> None:
    """Reject a document whose values, aliases expanded, exceed MAX_YAML_NODES (or that refers to
    itself). Sizes are memoized per node, so a bomb is measured without expanding it."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            raise RecipeError(source, [("<yaml>", _where(node), "no recursive alias (a value containing itself)")])
        open_nodes.add(id(node))
        children = (
            node.value
            if isinstance(node, yaml.SequenceNode)
            else ([n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
        )
        total = 1
        for child in children:
            total += size(child)
            if total > MAX_YAML_NODES:
                raise RecipeError(
                    source,
                    [
                        (
                            "<yaml>",
                            _where(node),
                            f"at most {MAX_YAML_NODES} values with aliases expanded (an alias bomb?)",
                        )
                    ],
                )
        open_nodes.discard(id(node))
        sizes[id(node)] = total
        return total

    size(root)


_YAML_TAG = "tag:yaml.org,2002:"
_PLAIN_TAGS = frozenset(_YAML_TAG + t for t in ("str", "int", "float", "bool", "null", "seq", "map"))
_PLAIN = "a string, number, boolean, null, list or mapping"


def _check_plain(loader: yaml.SafeLoader, root: yaml.Node, source: str) -> None:
    """Refuse what safe_load reads without a word: a key given twice in one mapping (the later one
    silently wins) and any tag but the plain ones (`!!binary` becomes bytes a string field takes,
    `!!set`, `!!omap`, a timestamp). Explicit plain tags must fit their text (`!!int abc`)."""
    seen: set[int] = set()

    def walk(node: yaml.Node, path: tuple) -> None:
        if id(node) in seen:  # an alias: checked where it was defined
            return
        seen.add(id(node))
        where = " at ".join(filter(None, (".".join(map(str, path)), _where(node))))  # the field, if any
        if node.tag not in _PLAIN_TAGS:
            tag = "!!" + node.tag.removeprefix(_YAML_TAG) if node.tag.startswith(_YAML_TAG) else node.tag
            what = f"the date {node.value}: quote it for a string" if tag == "!!timestamp" else f"a {tag} tag"
            raise RecipeError(source, [("<yaml>", where, f"{_PLAIN}, not {what}")])
        if isinstance(node, yaml.ScalarNode):
            try:
                loader.construct_object(node)  # memoized: construct_document reuses it
            except (ValueError, KeyError, IndexError):
                tag = "!!" + node.tag.removeprefix(_YAML_TAG)
                raise RecipeError(
                    source, [("<yaml>", where, f"text that reads as {tag}, not {node.value!r}")]
                ) from None
        elif isinstance(node, yaml.SequenceNode):
            for i, child in enumerate(node.value):
                walk(child, (*path, i))
        else:
            keys: dict[Any, yaml.Node] = {}
            for key, value in node.value:
                if key.tag == _YAML_TAG + "merge":  # `<<: *base`: its keys may be overridden, as YAML says
                    walk(value, path)
                    continue
                walk(key, path)
                name = "<key>"  # a list or mapping as a key: refused when the mapping is built
                if isinstance(key, yaml.ScalarNode):
                    name = loader.construct_object(key)
                    if name in keys:
                        both = f"{_where(keys[name])} and {_where(key)}"
                        allowed = "a key given once per mapping (the second would silently replace the first)"
                        raise RecipeError(source, [(".".join(map(str, (*path, name))), both, allowed)])
                    keys[name] = key
                walk(value, (*path, name))

    walk(root, ())


def _where(node: yaml.Node) -> str:
    return f"line {node.start_mark.line + 1}, column {node.start_mark.column + 1}"


def recipe_from_dict(data: dict, base_dir: Path | None = None) -> Recipe:
    return _validate(data, "<dict>", base_dir)
