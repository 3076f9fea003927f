"""Transparent-object masks, torch-free: the scores of ``opacify benchmark segmentation`` and its
non-learned colour baseline.

Scores, per frame, of a predicted glass mask against the frame's ``mask_tr``:

* **IoU** |P ∩ G| / |P ∪ G| (1 when both are empty), **precision** |P ∩ G| / |P| (undefined, ``None``,
  when nothing is predicted), **recall** |P ∩ G| / |G| (``None`` on a frame without glass);
* **boundary F** as DAVIS's (Perazzi et al., CVPR 2016, ``db_eval_boundary``): both masks' one-pixel
  boundary maps (``boundary_map``, DAVIS's ``seg2bmap``), a boundary pixel matched when the other
  mask's boundary lies within ``BOUNDARY_PX`` = 3 pixels (a disk; DAVIS's 0.008 of the image diagonal
  is 2.9 px at 320x180, rounded up as DAVIS does), F = 2PR / (P + R); 1 when neither has a boundary,
  0 when only one has.

Means are over frames (as ``opacify eval`` averages images), over the frames where a score is defined.

The colour baseline: glass where the colour differs from a Gaussian-blurred copy of the image by more
(or less) than a threshold; blur, threshold and direction are chosen on synthetic frames only
(``fit_colour_baseline``), never on the real ones.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from generator.benchmark.frames import RGB_MEAN, RGB_STD, Frame

BOUNDARY_PX = 3
METRICS = ("iou", "precision", "recall", "boundary_f")
PROBABILITY = 0.5  # a network's glass: sigmoid(logit) >= this

COLOUR_SIGMAS_PX = (1.0, 2.0, 4.0, 8.0, 16.0)  # the blur's standard deviation, at the model's size
COLOUR_THRESHOLDS = tuple(float(t) for t in 2.0 ** np.arange(0.0, 7.01, 0.25))  # RGB distance, 0-255 units


def rgb_inputs(rgb: np.ndarray) -> np.ndarray:
    """float32 (3, H, W): the colour normalised as the depth network's (``frames.network_inputs``)."""
    return ((rgb.astype(np.float32) / 255.0 - RGB_MEAN) / RGB_STD).transpose(2, 0, 1).copy()


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def region_scores(pred: np.ndarray, gt: np.ndarray) -> dict[str, float | None]:
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    inter = int(np.count_nonzero(pred & gt))
    union = int(np.count_nonzero(pred | gt))
    return {
        "iou": inter / union if union else 1.0,
        "precision": _ratio(inter, int(np.count_nonzero(pred))),
        "recall": _ratio(inter, int(np.count_nonzero(gt))),
    }


def boundary_map(mask: np.ndarray) -> np.ndarray:
    """DAVIS's ``seg2bmap`` at the mask's own size: a pixel is boundary where it differs from its right,
    lower or lower-right neighbour (the last row and column compare along the image edge only)."""
    seg = np.asarray(mask, bool)
    e, s, se = np.zeros_like(seg), np.zeros_like(seg), np.zeros_like(seg)
    e[:, :-1] = seg[:, 1:]
    s[:-1, :] = seg[1:, :]
    se[:-1, :-1] = seg[1:, 1:]
    b = (seg ^ e) | (seg ^ s) | (seg ^ se)
    b[-1, :] = seg[-1, :] ^ e[-1, :]
    b[:, -1] = seg[:, -1] ^ s[:, -1]
    b[-1, -1] = False
    return b


def _disk(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return (x * x + y * y <= radius * radius).astype(np.uint8)


def boundary_f(pred: np.ndarray, gt: np.ndarray, tolerance: int = BOUNDARY_PX) -> dict[str, float]:
    """Boundary precision, recall and F of ``pred`` against ``gt`` (DAVIS's F measure)."""
    pb, gb = boundary_map(pred), boundary_map(gt)
    n_p, n_g = int(pb.sum()), int(gb.sum())
    if n_p == 0 and n_g == 0:
        return {"precision": 1.0, "recall": 1.0, "f": 1.0}
    if n_p == 0 or n_g == 0:
        return {"precision": float(n_p == 0), "recall": float(n_g == 0), "f": 0.0}
    disk = _disk(tolerance)
    near_g = cv2.dilate(gb.astype(np.uint8), disk) > 0
    near_p = cv2.dilate(pb.astype(np.uint8), disk) > 0
    precision = float((pb & near_g).sum()) / n_p
    recall = float((gb & near_p).sum()) / n_g
    f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f": f}


def frame_scores(pred: np.ndarray, gt: np.ndarray, tolerance: int = BOUNDARY_PX) -> dict[str, float | None]:
    return region_scores(pred, gt) | {"boundary_f": boundary_f(pred, gt, tolerance)["f"]}


def mean_scores(per_frame: list[dict]) -> dict[str, float | None]:
    """Each metric's mean over the frames where it is defined (None where it is defined on none)."""
    out = {}
    for m in METRICS:
        values = [s[m] for s in per_frame if s[m] is not None]
        out[m] = float(np.mean(values)) if values else None
    return out


def score_masks(frames: list[Frame], predictions: list[np.ndarray], tolerance: int = BOUNDARY_PX) -> dict:
    """{"mean": metric -> mean over frames, "frames": frame name -> metric -> score}."""
    per = {f.name: frame_scores(p, f.mask_tr, tolerance) for f, p in zip(frames, predictions, strict=True)}
    return {"mean": mean_scores(list(per.values())), "frames": per}


# -- the colour baseline -------------------------------------------------------------------------------


def colour_difference(rgb: np.ndarray, sigma: float) -> np.ndarray:
    """float32 (H, W): the RGB distance (0-255 units) of each pixel to a Gaussian blur of the image."""
    image = rgb.astype(np.float32)
    blurred = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    return np.sqrt(((image - blurred) ** 2).sum(-1))


@dataclass(frozen=True)
class ColourBaseline:
    """Glass where ``colour_difference(rgb, sigma)`` is above (or, ``above`` False, at most) ``threshold``."""

    sigma: float
    threshold: float
    above: bool = True

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        d = colour_difference(rgb, self.sigma)
        return d > self.threshold if self.above else d <= self.threshold

    def describe(self) -> str:
        side = ">" if self.above else "<="
        return f"|RGB - blur(RGB, σ={self.sigma:g} px)| {side} {self.threshold:.3g} (0-255)"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def of(cls, data: dict) -> ColourBaseline:
        return cls(float(data["sigma"]), float(data["threshold"]), bool(data["above"]))


def _ious(d: np.ndarray, gt: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IoU of d > t and of d <= t against ``gt``, for every t (sorted counts, not one mask per t)."""
    flat, glass = np.sort(d.ravel()), np.sort(d[gt])
    n, n_g = flat.size, glass.size
    at_most = np.searchsorted(flat, thresholds, side="right")
    glass_at_most = np.searchsorted(glass, thresholds, side="right")

    def iou(pred: np.ndarray, inter: np.ndarray) -> np.ndarray:
        union = pred + n_g - inter
        return np.where(union > 0, inter / np.maximum(union, 1), 1.0)

    return iou(n - at_most, n_g - glass_at_most), iou(at_most, glass_at_most)


def fit_colour_baseline(
    frames: list[Frame],
    sigmas: tuple[float, ...] = COLOUR_SIGMAS_PX,
    thresholds: tuple[float, ...] = COLOUR_THRESHOLDS,
) -> tuple[ColourBaseline, float]:
    """The blur, threshold and direction with the highest mean IoU on ``frames`` (synthetic), and that IoU;
    ties go to the first in (sigma, above before at-most, threshold) order."""
    t = np.asarray(thresholds, np.float32)  # compared as predict() compares: in float32
    best: tuple[float, ColourBaseline] | None = None
    for sigma in sigmas:
        above, below = np.zeros(t.size), np.zeros(t.size)
        for f in frames:
            a, b = _ious(colour_difference(f.rgb, sigma), f.mask_tr, t)
            above += a
            below += b
        for side, total in ((True, above), (False, below)):
            i = int(np.argmax(total))
            score = float(total[i] / len(frames))
            if best is None or score > best[0]:
                best = (score, ColourBaseline(float(sigma), float(t[i]), side))
    return best[1], best[0]
