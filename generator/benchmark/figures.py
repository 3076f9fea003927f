"""The benchmark's report: ``report.html`` (tables, loss curve, error maps, self-contained),
``loss.png`` and ``errors/<frame>.png`` (colour | raw | each model | ground truth, then the absolute
errors). Drawn with OpenCV, embedded as base64."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import cv2
import numpy as np

from generator.benchmark.frames import Frame
from generator.image_codecs import encode_png
from generator.report.metrics import THRESHOLDS

ERROR_RANGE_M = 0.10  # error maps saturate at 10 cm
TILE_HEIGHT = 180
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)]  # RGB, one per model


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    tile = tile.copy()
    cv2.rectangle(tile, (0, 0), (8 + 8 * len(text), 18), (0, 0, 0), -1)
    cv2.putText(tile, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _depth_tile(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    d = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    rgb = cv2.applyColorMap((255 * d).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    return np.where((depth > 0)[..., None], rgb, 0).astype(np.uint8)


def _error_tile(pred: np.ndarray, gt: np.ndarray, mask_tr: np.ndarray) -> np.ndarray:
    err = np.clip(np.abs(np.where(pred > 0, pred, 0) - gt) / ERROR_RANGE_M, 0, 1)
    rgb = cv2.applyColorMap((255 * err).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
    rgb = np.where((gt > 0)[..., None], rgb, 40).astype(np.uint8)
    edges = cv2.morphologyEx(mask_tr.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    rgb[edges] = (0, 255, 255)  # outline Ω_tr
    return rgb


def error_sheet(frame: Frame, predictions: dict[str, np.ndarray]) -> np.ndarray:
    """Two rows: depths (colour, each prediction, GT) and absolute errors (0-10 cm, Ω_tr outlined)."""
    valid = frame.gt[frame.gt > 0]
    lo, hi = (float(np.percentile(valid, 1)), float(np.percentile(valid, 99))) if valid.size else (0.0, 1.0)
    top = [_label(frame.rgb, "colour")]
    top += [_label(_depth_tile(p, lo, hi), name) for name, p in predictions.items()]
    top.append(_label(_depth_tile(frame.gt, lo, hi), f"ground truth {lo:.2f}-{hi:.2f} m"))
    bottom = [_label(np.full_like(frame.rgb, 40), f"|error| 0-{100 * ERROR_RANGE_M:.0f} cm")]
    bottom += [_label(_error_tile(p, frame.gt, frame.mask_tr), name) for name, p in predictions.items()]
    bottom.append(_label(np.full_like(frame.rgb, 40), "(no error map)"))
    sheet = np.vstack([np.hstack(top), np.hstack(bottom)])
    scale = TILE_HEIGHT / frame.rgb.shape[0]
    return cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else sheet


def loss_plot(curves: dict[str, list[float]], size: tuple[int, int] = (640, 320)) -> np.ndarray:
    """Training loss per step (log scale, 2 % moving mean), one colour per model."""
    W, H = size
    image = np.full((H, W, 3), 255, np.uint8)
    left, right, top, bottom = 60, 10, 20, 30
    smoothed = {}
    for name, losses in curves.items():
        a = np.log10(np.maximum(np.asarray(losses, np.float64), 1e-9))
        k = max(1, len(a) // 50)
        smoothed[name] = np.convolve(a, np.ones(k) / k, mode="valid") if len(a) >= k else a
    values = np.concatenate([v for v in smoothed.values() if len(v)]) if smoothed else np.zeros(1)
    lo, hi = float(values.min()), float(values.max()) + 1e-6
    steps = max((len(v) for v in curves.values()), default=1)
    cv2.rectangle(image, (left, top), (W - right, H - bottom), (0, 0, 0), 1)
    for exponent in range(int(np.floor(lo)), int(np.ceil(hi)) + 1):
        y = int(H - bottom - (exponent - lo) / (hi - lo) * (H - top - bottom))
        if top <= y <= H - bottom:
            cv2.putText(image, f"1e{exponent}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, f"step (0-{steps})", (W // 2 - 40, H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for i, (name, v) in enumerate(smoothed.items()):
        if len(v) < 2:
            continue
        xs = left + np.arange(len(v)) / (len(v) - 1) * (W - left - right)
        ys = H - bottom - (v - lo) / (hi - lo) * (H - top - bottom)
        colour = COLOURS[i % len(COLOURS)][::-1]
        cv2.polylines(image, [np.stack([xs, ys], 1).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cv2.putText(image, name, (left + 8, top + 14 + 14 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    return image[..., ::-1]  # RGB


def _png_tag(image: np.ndarray, alt: str) -> str:
    data = base64.b64encode(encode_png(image)).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def table_html(rows: dict[str, dict], regions: tuple[str, ...]) -> str:
    head = "".join(
        f"<th>{r} RMSE m</th><th>{r} REL</th><th>{r} MAE m</th>"
        + "".join(f"<th>{r} δ<{t:.2f} %</th>" for t in THRESHOLDS)
        for r in regions
    )
    body = ""
    for name, result in rows.items():
        cells = ""
        for r in regions:
            m = result.get(r)
            if m is None:
                cells += "<td>-</td>" * (3 + len(THRESHOLDS))
                continue
            cells += f"<td>{m['rmse']:.4f}</td><td>{m['rel']:.4f}</td><td>{m['mae']:.4f}</td>"
            cells += "".join(f"<td>{100 * m[f'delta_{t:.2f}']:.1f}</td>" for t in THRESHOLDS)
        body += f"<tr><th>{html.escape(name)}</th>{cells}</tr>"
    return f"<table><tr><th>method</th>{head}</tr>{body}</table>"


def _change(gain: float) -> str:
    return f"{100 * abs(gain):.1f} % {'lower' if gain >= 0 else 'higher'}"


def _write_assets(
    run_dir: Path, summary: dict, sheets: dict[str, np.ndarray], curves: dict[str, list[float]]
) -> np.ndarray:
    """results.json, loss.png and errors/<frame>.png under ``run_dir``; returns the loss plot."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "results.json").write_text(json.dumps(summary, indent=1))
    loss = loss_plot(curves)
    (run_dir / "loss.png").write_bytes(encode_png(loss))
    (run_dir / "errors").mkdir(exist_ok=True)
    for name, sheet in sheets.items():
        (run_dir / "errors" / f"{name.replace('/', '_')}.png").write_bytes(encode_png(sheet))
    return loss


def write_report(run_dir: Path, summary: dict, sheets: dict[str, np.ndarray], curves: dict[str, list[float]]) -> Path:
    """Write loss.png, errors/*.png, results.json and report.html under ``run_dir``; returns the HTML path."""
    loss = _write_assets(run_dir, summary, sheets, curves)
    regions = tuple(r for r in ("tr", "obj", "all") if any(r in v for v in summary["results"].values()))
    gains = "".join(
        f"<li>{html.escape(name)}: Ω_tr RMSE {_change(g['tr_rmse'])}, whole-image RMSE {_change(g['all_rmse'])} "
        "than the raw sensor's</li>"
        for name, g in summary["gain_vs_raw"].items()
    )
    real = summary["real"]
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>Opacify depth-completion benchmark</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse;font-size:13px}}
td,th{{border:1px solid #ccc;padding:3px 6px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>Depth completion: trained on Opacify, scored on real frames</h1>
<p>{real["frames"]} real frames ({html.escape(real["layout"])} layout, {html.escape(real["folder"])}), scored at
{summary["camera"]["size"][0]}x{summary["camera"]["size"][1]} in the model's camera; metrics averaged over images
(as <code>opacify eval</code>); holes in a prediction score as 0 m.</p>
{table_html(summary["results"], regions)}
<ul>{gains}</ul>
<h2>Training loss</h2>{_png_tag(loss, "training loss")}
<h2>Error maps</h2>{"".join(f"<h3>{html.escape(n)}</h3>{_png_tag(s, n)}" for n, s in sheets.items())}
<h2>Run</h2><pre>{html.escape(json.dumps({k: summary[k] for k in ("config", "datasets", "camera")}, indent=1))}</pre>
</body></html>"""
    path = run_dir / "report.html"
    path.write_text(page)
    return path


# -- segmentation (``opacify benchmark segmentation``) -------------------------------------------------

MASK_HIT, MASK_FALSE, MASK_MISSED = (40, 200, 40), (235, 40, 40), (40, 110, 255)  # RGB: hit, false glass, missed
MASK_METRICS = (("iou", "IoU"), ("precision", "precision"), ("recall", "recall"), ("boundary_f", "boundary F"))


def mask_overlay(rgb: np.ndarray, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """The picture in dim grey, glass found green, false glass red, glass missed blue."""
    grey = np.repeat(rgb.astype(np.float32).mean(-1, keepdims=True) * 0.7, 3, -1)
    for where, colour in ((pred & gt, MASK_HIT), (pred & ~gt, MASK_FALSE), (~pred & gt, MASK_MISSED)):
        grey[where] = 0.35 * grey[where] + 0.65 * np.asarray(colour, np.float32)
    return np.clip(grey, 0, 255).astype(np.uint8)


def mask_sheet(frame: Frame, predictions: dict[str, np.ndarray], scores: dict[str, dict] | None = None) -> np.ndarray:
    """One row: colour, the ground truth, then each method's mask over the picture (labelled with its IoU)."""
    tiles = [_label(frame.rgb, "colour"), _label(mask_overlay(frame.rgb, frame.mask_tr, frame.mask_tr), "mask_tr")]
    for name, pred in predictions.items():
        text = name if scores is None else f"{name} {_score_text(scores[name]['iou'])}"
        tiles.append(_label(mask_overlay(frame.rgb, pred, frame.mask_tr), text))
    sheet = np.hstack(tiles)
    scale = TILE_HEIGHT / frame.rgb.shape[0]
    return cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else sheet


def _score_text(value: float | None) -> str:
    return "—" if value is None else f"{value:.3f}"


def mask_rows(results: dict) -> list[tuple[str, str, list[str]]]:
    """(method, "mean" or frame name, the four scores as text), every method's mean first."""
    rows = []
    for method, result in results.items():
        for frame, scores in {"mean": result["mean"], **result["frames"]}.items():
            rows.append((method, frame, [_score_text(scores[m]) for m, _ in MASK_METRICS]))
    return rows


def mask_table_markdown(summary: dict) -> str:
    px = summary["boundary_px"]
    head = ["method", "frame", *(f"{t} ({px} px)" if m == "boundary_f" else t for m, t in MASK_METRICS)]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for method, frame, cells in mask_rows(summary["results"]):
        if frame == "mean":
            lines.append(f"| **{method}** | **mean** | " + " | ".join(f"**{c}**" for c in cells) + " |")
        else:
            lines.append(f"| {method} | {frame} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _mask_table_html(summary: dict) -> str:
    px = summary["boundary_px"]
    head = "".join(f"<th>{t}{f' ({px} px)' if m == 'boundary_f' else ''}</th>" for m, t in MASK_METRICS)
    body = ""
    for method, frame, cells in mask_rows(summary["results"]):
        style = ' style="font-weight:bold"' if frame == "mean" else ""
        body += f"<tr{style}><th>{html.escape(method)}</th><td>{html.escape(frame)}</td>"
        body += "".join(f"<td>{c}</td>" for c in cells) + "</tr>"
    return f"<table><tr><th>method</th><th>frame</th>{head}</tr>{body}</table>"


def write_mask_report(
    run_dir: Path, summary: dict, sheets: dict[str, np.ndarray], curves: dict[str, list[float]]
) -> Path:
    """results.json, loss.png, errors/*.png, report.md (the table) and report.html; returns the HTML path."""
    loss = _write_assets(run_dir, summary, sheets, curves)
    real, (w, h) = summary["real"], summary["camera"]["size"]
    intro = (
        f"{real['frames']} real frames ({real['layout']} layout, {real['folder']}), scored at {w}x{h} in the model's "
        f"camera against their transparent masks; means over frames. Boundary F: DAVIS's, {summary['boundary_px']} px "
        "tolerance. Precision is undefined (—) where a method predicts no glass."
    )
    baselines = "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in summary["baselines"].items())
    (run_dir / "report.md").write_text(
        "# Segmentation: trained on Opacify, scored on real frames\n\n"
        + intro
        + "\n\n"
        + "".join(f"- **{k}**: {v}\n" for k, v in summary["baselines"].items())
        + "\n"
        + mask_table_markdown(summary)
    )
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>Opacify segmentation benchmark</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse;font-size:13px}}
td,th{{border:1px solid #ccc;padding:3px 6px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>Transparent-object segmentation: trained on Opacify, scored on real frames</h1>
<p>{html.escape(intro)}</p><ul>{baselines}</ul>
{_mask_table_html(summary)}
<h2>Training loss</h2>{_png_tag(loss, "training loss")}
<h2>Masks</h2><p>Green: glass found; red: false glass; blue: glass missed.</p>
{"".join(f"<h3>{html.escape(n)}</h3>{_png_tag(s, n)}" for n, s in sheets.items())}
<h2>Run</h2><pre>{html.escape(json.dumps({k: summary[k] for k in ("config", "datasets", "camera")}, indent=1))}</pre>
</body></html>"""
    path = run_dir / "report.html"
    path.write_text(page)
    return path
