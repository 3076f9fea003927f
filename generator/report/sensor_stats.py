"""How a raw depth map fails, per frame, measured the same way on simulated and real RealSense
depth: holes on the glass, returns behind the glass and how far, holes on everything else.

Pure numpy on metres (0 = no return / no label). `sensor_stats` takes one frame's raw depth, its
ground truth (the first surface: glass, or the spray-painted replica in real data) and the
transparent mask; `summarize` gives median and range per statistic over frames; `check` holds a
summary against a `Reference` (REAL_D435: the ClearGrasp real-val D435 frames). Shared by
bench/bench_sensor_realism.py and the tests; docs/depth-completion.md "How real is the raw depth".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BEHIND_M = 0.01  # a return this much farther than the first surface is "behind the glass"
STATISTICS = (
    "glass_holes",  # glass pixels with no return (real GT may have holes of its own: counted too)
    "glass_behind",  # of glass pixels with a return (and GT), the share > BEHIND_M behind the first surface
    "glass_error_m",  # median |raw - GT| of those glass returns
    "other_holes",  # non-glass pixels with a surface (GT > 0) and no return
    "frame_holes",  # every pixel with a surface and no return
    "frame_error_m",  # median |raw - GT| where both exist
    "frame_bad",  # share of returns more than BEHIND_M off (either way)
)


def sensor_stats(raw_m: np.ndarray, gt_m: np.ndarray, mask_tr: np.ndarray, behind_m: float = BEHIND_M) -> dict:
    """One frame's STATISTICS (shares 0..1, errors in metres); None where a statistic has no pixels
    (no glass, no glass return ...)."""
    raw, gt = (np.nan_to_num(np.asarray(a, np.float64), nan=0.0, posinf=0.0) for a in (raw_m, gt_m))
    glass = np.asarray(mask_tr) > 0
    if not raw.shape == gt.shape == glass.shape:
        raise ValueError(f"sensor_stats: raw {raw.shape}, gt {gt.shape} and mask_tr {glass.shape} differ")
    surface, returned = gt > 0, raw > 0
    both = surface & returned
    error = np.abs(raw - gt)
    glass_ret = glass & both
    return {
        "glass_holes": _share(~returned, glass),
        "glass_behind": _share(raw - gt > behind_m, glass_ret),
        "glass_error_m": _median(error[glass_ret]),
        "other_holes": _share(~returned, ~glass & surface),
        "frame_holes": _share(~returned, surface),
        "frame_error_m": _median(error[both]),
        "frame_bad": _share(error > behind_m, both),
    }


def _share(hit: np.ndarray, among: np.ndarray) -> float | None:
    n = int(among.sum())
    return float((hit & among).sum() / n) if n else None


def _median(values: np.ndarray) -> float | None:
    return float(np.median(values)) if values.size else None


def summarize(per_frame: list[dict]) -> dict:
    """{statistic: {"median", "min", "max", "n"}} over the frames that have it (None left out)."""
    out = {}
    for key in STATISTICS:
        values = np.array([s[key] for s in per_frame if s.get(key) is not None], float)
        out[key] = (
            {
                "median": float(np.median(values)),
                "min": float(values.min()),
                "max": float(values.max()),
                "n": values.size,
            }
            if values.size
            else {"median": None, "min": None, "max": None, "n": 0}
        )
    return out


@dataclass(frozen=True)
class Reference:
    """A real sensor's per-frame medians and ranges, and the band a simulation's median must land in."""

    name: str
    frames: int
    median: dict  # statistic -> real median
    range: dict  # statistic -> (min, max) over the real frames
    targets: dict  # statistic -> (low, high) the simulated median must lie in

    def check(self, summary: dict) -> list[dict]:
        """One row per target: statistic, simulated median, real median and range, target, passed."""
        rows = []
        for key, (low, high) in self.targets.items():
            value = summary.get(key, {}).get("median")
            rows.append(
                {
                    "statistic": key,
                    "value": value,
                    "real_median": self.median.get(key),
                    "real_range": self.range.get(key),
                    "target": (low, high),
                    "passed": None if value is None else bool(low <= value <= high),
                }
            )
        return rows


def reference(name: str, frames: int, median: dict, ranges: dict) -> Reference:
    """A Reference whose targets say "fails like the real sensor": glass holes and glass behind inside
    the real range, the glass error within 2x of the real median, other holes at most the real maximum."""
    targets = {
        "glass_holes": ranges["glass_holes"],
        "glass_behind": ranges["glass_behind"],
        "glass_error_m": (median["glass_error_m"] / 2, median["glass_error_m"] * 2),
        "other_holes": (0.0, ranges["other_holes"][1]),
    }
    return Reference(name, frames, dict(median), dict(ranges), targets)


def reference_from_summary(name: str, summary: dict) -> Reference:
    """The Reference of real frames' `summarize` result (e.g. a user's own sensor)."""
    keys = ("glass_holes", "glass_behind", "glass_error_m", "other_holes")
    return reference(
        name,
        int(summary["glass_holes"]["n"]),
        {k: summary[k]["median"] for k in keys},
        {k: (summary[k]["min"], summary[k]["max"]) for k in keys},
    )


# The real D435 frames' statistics: ClearGrasp real-val (4 frames of glass on a table; GT = the spray-painted replica).
REAL_D435 = reference(
    "RealSense D435 (ClearGrasp real-val, 4 frames)",
    4,
    {"glass_holes": 0.55, "glass_behind": 0.74, "glass_error_m": 0.034, "other_holes": 0.07},
    {
        "glass_holes": (0.29, 0.77),
        "glass_behind": (0.53, 0.89),
        "glass_error_m": (0.011, 0.049),
        "other_holes": (0.02, 0.27),
    },
)


def format_summary(summaries: dict[str, dict], reference: Reference | None = None) -> list[str]:
    """A Markdown table: one row per statistic, one column per summary ("median (min-max)"), and the
    reference's real column when given."""
    names = list(summaries)
    head = ["statistic", *([reference.name] if reference else []), *names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in STATISTICS:
        cells = [key]
        if reference:
            real = reference.median.get(key)
            lo_hi = reference.range.get(key)
            cells.append("-" if real is None else f"{real:.3f} ({lo_hi[0]:.3f}-{lo_hi[1]:.3f})")
        for name in names:
            s = summaries[name].get(key, {})
            cells.append("-" if s.get("median") is None else f"{s['median']:.3f} ({s['min']:.3f}-{s['max']:.3f})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines
