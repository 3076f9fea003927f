"""The `render:` section: the Cycles settings both images of the pair share (`RenderSettings`),
their adaptive sampling and denoising (`Quality`, `DENOISE_PREFILTERS`, `DENOISE_QUALITIES`) and
the light-path limits the opaque twin may render with (`LightPaths`). generator.render.cycles
applies them; generator.scene records the quality settings in each sample's description.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from generator.recipe.base import FieldProblem, Strict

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
