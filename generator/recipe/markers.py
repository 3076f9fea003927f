"""The ArUco pose plate (`markers:`, `Markers`, on one of the cv2.aruco dictionaries of
`ARUCO_SIZES`) and the augmentation that inpaints it away again (`augment:`, `Inpainting`, when
`outputs` has `augmented`): together, because the second exists only with the first.
generator.scene builds the plate; generator.labels inpaints it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from generator.recipe.base import FieldProblem, Range, Strict, _bounded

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
