"""Auto-exposure of one sample, metered on the linear transparent image (docs/camera.md "Exposure").

A camera's evaluative metering in two rules: bring the geometric-mean luminance to `key` (middle grey,
Reinhard et al.'s "key"), then lower the exposure until the `highlight_percentile` of the brightest
channel is at most `highlight_max` (highlight protection: clipping is what ruins the glass). A seeded
compensation (`ev_offset`) is added before the highlight rule, so protection always wins. Exposures
are in stops like Blender's Film > Exposure: the linear image is multiplied by 2**ev.
"""

from __future__ import annotations

import numpy as np

from generator.recipe import Exposure

REC709_LUMA = np.array([0.2126, 0.7152, 0.0722])  # luminance of linear Rec.709 / sRGB primaries
_FLOOR = 1e-4  # black pixels must not send the log-mean to -inf
WHITE_SHARE = 0.98  # default highlight_max: this share of the tone curve's white (a little headroom)


def luminance(linear: np.ndarray) -> np.ndarray:
    """Rec.709 luminance Y of finite linear RGB (..., 3)."""
    return linear @ REC709_LUMA


def meter(linear: np.ndarray, settings: Exposure, offset_ev: float, white: float = 1.0) -> dict:
    """The exposure of one sample (stops) and how it was reached, for meta.json["imaging"]["exposure"].
    `white`: the linear value the tone curve turns into full white (tone.linear_white)."""
    if settings.mode == "fixed":
        return {"mode": "fixed", "ev": float(settings.ev), "scale": float(2.0**settings.ev)}
    finite = np.nan_to_num(linear, nan=0.0, posinf=0.0)
    lum = np.maximum(luminance(finite), 0.0)
    log_mean = float(np.exp(np.mean(np.log(lum + _FLOOR))))
    lo, hi = settings.ev_limits
    metered = float(np.clip(np.log2(settings.key / max(log_mean, _FLOOR)), lo, hi))
    brightest = float(np.percentile(finite.max(axis=-1), settings.highlight_percentile))
    highlight_max = settings.highlight_max if settings.highlight_max is not None else WHITE_SHARE * white
    limit = float(np.log2(highlight_max / brightest)) if brightest > 0 else hi
    ev = float(np.clip(min(metered + offset_ev, limit), lo, hi))
    return {
        "mode": "auto",
        "ev": ev,
        "scale": float(2.0**ev),
        "ev_metered": metered,
        "ev_offset": float(offset_ev),
        "ev_highlight_limit": limit,
        "highlight_limited": bool(metered + offset_ev > limit),
        "log_mean_luminance": log_mean,
        "highlight_value": brightest,
        "highlight_max": highlight_max,
    }
