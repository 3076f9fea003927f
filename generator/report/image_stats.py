"""Per-image statistics a camera engineer checks first: clipping, crushed shadows, how much of the
frame is glass, the metered exposure (docs/camera.md "Image statistics").

Pure numpy on decoded members: `image_stats` takes one 8-bit sRGB image with its masks, `summarize`
turns a list of them into median / p95 per statistic, and `check` holds a summary against
THRESHOLDS, the targets a camera-like image must meet. Shared by `opacify report`
(generator.report.html) and bench/bench_camera.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.imaging.exposure import REC709_LUMA
from generator.scene.description import SCENERY

CLIP_LEVEL = 254  # a channel at or above this 8-bit code is clipped (254: JPEG / rounding leave 255 - 1)
CRUSH_LEVEL = 2  # every channel at or below this 8-bit code is crushed black
STATISTICS = (
    "clipped_white",
    "clipped_any",
    "clipped_glass",
    "crushed_black",
    "glass_coverage",
    "object_coverage",
    "objects_in_frame",
    "mean_luma",
    "at_255_r",
    "at_255_g",
    "at_255_b",
)
NOT_SHARES = ("objects_in_frame", "mean_luma")  # a count and a mean; every other statistic is a share
SHARES = tuple(s for s in STATISTICS if s not in NOT_SHARES)  # shown in % (clipped_glass: of the glass)
EXPOSURE_FIELDS = ("ev_metered", "ev_offset", "ev")  # meta.json imaging.exposure, in stops


@dataclass(frozen=True)
class Threshold:
    """One target a camera-like image must meet: `aggregate` of `statistic` `op` `limit`."""

    statistic: str
    aggregate: str  # "median" or "p95"
    op: str  # "<" or ">="
    limit: float
    recipes: tuple[str, ...] | None = None  # the recipes it is required of (None: all)

    @property
    def label(self) -> str:
        return f"{self.aggregate} {self.op} {100 * self.limit:g} %"

    def applies_to(self, recipe_name: str | None) -> bool:
        return self.recipes is None or recipe_name in self.recipes

    def holds(self, value: float) -> bool:
        return value < self.limit if self.op == "<" else value >= self.limit


COVERAGE_RECIPES = ("quickstart", "tabletop", "depth_completion")
THRESHOLDS = (
    Threshold("clipped_white", "median", "<", 0.01),
    Threshold("clipped_white", "p95", "<", 0.05),
    Threshold("clipped_any", "median", "<", 0.05),
    Threshold("clipped_glass", "median", "<", 0.02),
    Threshold("crushed_black", "median", "<", 0.02),
    Threshold("glass_coverage", "median", ">=", 0.05, COVERAGE_RECIPES),
)


def image_stats(
    rgb8: np.ndarray,
    mask_tr: np.ndarray | None = None,
    mask_obj: np.ndarray | None = None,
    exclude_ids=(),
) -> dict:
    """Shares (0..1) of the frame of one (H, W, 3) uint8 image; None where the mask is absent.

    clipped_white: every channel >= CLIP_LEVEL; clipped_any: any channel; clipped_glass: any channel,
    among the mask_tr pixels (None without glass); crushed_black: every channel <= CRUSH_LEVEL;
    glass_coverage: mask_tr > 0; object_coverage: mask_obj > 0 outside `exclude_ids` (the table, the
    marker plate: see scenery_ids); objects_in_frame: distinct such ids; mean_luma: Rec. 709 Y' / 255;
    at_255_r/g/b: each channel's share at 255 (a colour cast pinned at white)."""
    rgb8 = np.asarray(rgb8)
    if rgb8.ndim != 3 or rgb8.shape[2] != 3 or rgb8.dtype != np.uint8:
        raise ValueError(f"image_stats: rgb8 must be an (H, W, 3) uint8 image, not {rgb8.dtype} {rgb8.shape}")
    high, low = rgb8 >= CLIP_LEVEL, rgb8 <= CRUSH_LEVEL
    clipped_any = high.any(-1)
    stats = {
        "clipped_white": float(high.all(-1).mean()),
        "clipped_any": float(clipped_any.mean()),
        "clipped_glass": None,
        "crushed_black": float(low.all(-1).mean()),
        "glass_coverage": None,
        "object_coverage": None,
        "objects_in_frame": None,
        "mean_luma": float((rgb8 @ REC709_LUMA).mean() / 255.0),
    }
    for c, name in enumerate("rgb"):
        stats[f"at_255_{name}"] = float((rgb8[..., c] == 255).mean())
    if mask_tr is not None:
        glass = _same_frame(mask_tr, rgb8, "mask_tr") > 0
        stats["glass_coverage"] = float(glass.mean())
        stats["clipped_glass"] = float(clipped_any[glass].mean()) if glass.any() else None
    if mask_obj is not None:
        ids = _same_frame(mask_obj, rgb8, "mask_obj")
        objects = (ids > 0) & ~np.isin(ids, list(exclude_ids))
        stats["object_coverage"] = float(objects.mean())
        stats["objects_in_frame"] = int(np.unique(ids[objects]).size)
    return stats


def _same_frame(mask: np.ndarray, rgb8: np.ndarray, name: str) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != rgb8.shape[:2]:
        raise ValueError(f"image_stats: {name} is {mask.shape}, the image {rgb8.shape[:2]}")
    return mask


def scenery_ids(meta: dict) -> list[int]:
    """Instance ids of meta.json's objects that are the set (SCENERY categories), not objects."""
    return [o["id"] for o in meta.get("objects", []) if o.get("category") in SCENERY]


def luma_histogram(rgb8: np.ndarray) -> np.ndarray:
    """(256,) int64 counts of the image's Rec. 709 luma codes (Y', rounded)."""
    luma = np.rint(np.asarray(rgb8) @ REC709_LUMA).astype(np.int64)
    return np.bincount(luma.ravel(), minlength=256)[:256]


def exposure_of(meta: dict) -> dict:
    """meta.json's imaging.exposure EVs (EXPOSURE_FIELDS that are numbers); {} when not recorded."""
    imaging = meta.get("imaging")
    exposure = imaging.get("exposure") if isinstance(imaging, dict) else None
    if not isinstance(exposure, dict):
        return {}
    return {
        k: float(exposure[k])
        for k in EXPOSURE_FIELDS
        if isinstance(exposure.get(k), (int, float)) and not isinstance(exposure.get(k), bool)
    }


def summarize(per_sample: list[dict]) -> dict:
    """{statistic: {"median", "p95", "n"}} over the samples that have it (None values are left out)."""
    known = (*STATISTICS, *EXPOSURE_FIELDS)
    keys = [k for k in known if any(k in s for s in per_sample)]
    keys += sorted({k for s in per_sample for k in s} - set(known))
    out = {}
    for key in keys:
        values = np.array([s[key] for s in per_sample if isinstance(s.get(key), (int, float))], float)
        if values.size:
            out[key] = {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)), "n": values.size}
        else:
            out[key] = {"median": None, "p95": None, "n": 0}
    return out


def check(summary: dict, recipe_name: str | None = None) -> list[dict]:
    """One row per THRESHOLD: statistic, aggregate, value, target, applies, required_of (recipe names or
    None: all), passed (None: no data, or not required of this recipe)."""
    rows = []
    for t in THRESHOLDS:
        value = summary.get(t.statistic, {}).get(t.aggregate)
        applies = t.applies_to(recipe_name)
        passed = None if value is None or not applies else t.holds(value)
        rows.append(
            {
                "statistic": t.statistic,
                "aggregate": t.aggregate,
                "value": value,
                "target": t.label,
                "applies": applies,
                "required_of": t.recipes,
                "passed": passed,
            }
        )
    return rows


def verdict(passed: bool | None) -> str:
    return {True: "PASS", False: "FAIL", None: "n/a"}[passed]


def format_checks(rows: list[dict]) -> list[str]:
    """Text lines of `check`'s rows, e.g. for the CLI: 'clipped_white median 20.6 % (target < 1 %) FAIL'."""
    lines = []
    for r in rows:
        value = "-" if r["value"] is None else f"{100 * r['value']:.2f} %"
        target = r["target"].split(" ", 1)[1]
        scope = "" if r["applies"] else f" (required of {', '.join(r['required_of'])})"
        lines.append(f"{r['statistic']} {r['aggregate']} {value} (target {target}){scope} {verdict(r['passed'])}")
    return lines
