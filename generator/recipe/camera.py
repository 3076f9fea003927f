"""The `camera:` section: where the camera stands and looks (`CameraSettings`: focal length,
distance, elevation, azimuth, jitter), its lens (`LensDistortion`), the framing rules that redraw a
view (`Framing`), the auto-exposure (`Exposure`), the tone curve to 8 bits (`TONE_CURVES`) and the
imaging sensor between the exposed linear light and the image (`CameraSensor`, `SensorNoise`).
generator.scene.sampling draws the views from it; generator.imaging develops the images.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from generator.recipe.base import FieldProblem, Range, Strict, UnitRange, _bounded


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
