"""``opacify report DIR --out report.html``: one static, self-contained HTML page about a dataset.

No server, no scripts, no network: contact sheets are PNG and charts are SVG, all embedded as
``data:`` URIs in ``<img>`` tags. Sections: summary (manifest), contact sheets (``generator.report.viewer``,
``sheet_rows`` samples per sheet, at most ``max_samples`` samples shown), per-modality statistics
(dtype, shape, min / mean / max over all samples), depth histogram (valid pixels) and per-sample
depth ranges, transparent-area fraction (``mask_tr`` pixels / image pixels) per sample, IOR and
roughness of the transparent materials, image statistics of the transparent images
(``generator.report.image_stats``: clipping, crushed black, glass and object coverage against the
targets of ``image_stats.THRESHOLDS``, the metered exposure when meta.json records it, a luma
histogram), per-sample timings (``meta.json`` ``timings``), and the full recipe.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from generator.dataset.manifest import read_manifest
from generator.dataset.target import Target
from generator.image_codecs import encode_png
from generator.report import image_stats as istats
from generator.report import scene_stats
from generator.report.viewer import contact_sheet, dataset_modalities
from generator.train.loader import MODALITIES, iter_samples

STAT_MODALITIES = (
    "transparent",
    "opaque",
    "mask_obj",
    "mask_tr",
    "depth",
    "normal",
    "transparent_linear",
    "opaque_linear",
    "stokes",
    "polarizers",
    "dolp",
    "aolp",
    "pol_raw",
    "plane_distance",
)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def svg_histogram(
    values,
    title: str,
    xlabel: str,
    bins: int = 30,
    width: int = 420,
    height: int = 220,
    value_range: tuple[float, float] | None = None,
) -> str:
    """A bar chart of ``values`` as a standalone SVG document."""
    values = np.asarray(values, float).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        return svg_counts(np.zeros(0), (0.0, 1.0), title, xlabel, width, height)
    lo, hi = value_range or (float(values.min()), float(values.max()))
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    counts, _ = np.histogram(values, bins=bins, range=(lo, hi))
    return svg_counts(counts, (lo, hi), title, xlabel, width, height)


def svg_counts(
    counts, value_range: tuple[float, float], title: str, xlabel: str, width: int = 420, height: int = 220
) -> str:
    """Bars of already-binned ``counts`` spanning ``value_range`` as a standalone SVG document."""
    counts = np.asarray(counts)
    bins, (lo, hi) = len(counts), value_range
    pad_l, pad_b, pad_t, pad_r = 44, 34, 24, 10
    body = [f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="13">{html.escape(title)}</text>']
    if counts.sum() == 0:
        body.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" font-size="12">no data</text>')
    else:
        pw, ph = width - pad_l - pad_r, height - pad_t - pad_b
        top = max(int(counts.max()), 1)
        bw = pw / bins
        for i, c in enumerate(counts):
            h = ph * c / top
            body.append(
                f'<rect x="{pad_l + i * bw:.2f}" y="{pad_t + ph - h:.2f}" width="{max(bw - 1, 0.5):.2f}" '
                f'height="{h:.2f}" fill="#3b7dd8"/>'
            )
        axis_y = pad_t + ph
        body += [
            f'<line x1="{pad_l}" y1="{axis_y}" x2="{pad_l + pw}" y2="{axis_y}" stroke="#333"/>',
            f'<line x1="{pad_l}" y1="{pad_t}" x2="{pad_l}" y2="{axis_y}" stroke="#333"/>',
            f'<text x="{pad_l}" y="{axis_y + 14}" font-size="11">{lo:.3g}</text>',
            f'<text x="{pad_l + pw}" y="{axis_y + 14}" font-size="11" text-anchor="end">{hi:.3g}</text>',
            f'<text x="{pad_l + pw / 2}" y="{height - 4}" font-size="11" text-anchor="middle">'
            f"{html.escape(xlabel)}</text>",
            f'<text x="{pad_l - 4}" y="{pad_t + 8}" font-size="11" text-anchor="end">{top}</text>',
            f'<text x="{pad_l - 4}" y="{axis_y}" font-size="11" text-anchor="end">0</text>',
        ]
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>'
        + "".join(body)
        + "</svg>"
    )


def svg_bars(
    labels: list[str], series: dict[str, list[float]], title: str, ylabel: str, width: int = 640, height: int = 240
) -> str:
    """Stacked bars, one per label (e.g. per-sample timings stacked by stage)."""
    colours = ["#3b7dd8", "#e07b39", "#4caf50", "#9c27b0", "#f2c12e", "#00acc1", "#8d6e63", "#ef5350"]
    pad_l, pad_b, pad_t, pad_r = 48, 30, 24, 130
    pw, ph = width - pad_l - pad_r, height - pad_t - pad_b
    totals = np.sum([np.asarray(v, float) for v in series.values()], axis=0) if series else np.zeros(len(labels))
    top = float(totals.max()) if len(labels) and totals.max() > 0 else 1.0
    bw = pw / max(len(labels), 1)
    body = [f'<text x="{(pad_l + pw / 2):.1f}" y="16" text-anchor="middle" font-size="13">{html.escape(title)}</text>']
    base = np.zeros(len(labels))
    for k, (name, vals) in enumerate(series.items()):
        c = colours[k % len(colours)]
        for i, v in enumerate(vals):
            h = ph * float(v) / top
            y = pad_t + ph - ph * base[i] / top - h
            body.append(
                f'<rect x="{pad_l + i * bw:.2f}" y="{y:.2f}" width="{max(bw - 1, 0.5):.2f}" '
                f'height="{h:.2f}" fill="{c}"/>'
            )
        base += np.asarray(vals, float)
        body.append(
            f'<rect x="{pad_l + pw + 10}" y="{pad_t + 16 * k}" width="10" height="10" fill="{c}"/>'
            f'<text x="{pad_l + pw + 24}" y="{pad_t + 16 * k + 9}" font-size="11">{html.escape(name)}</text>'
        )
    axis_y = pad_t + ph
    body += [
        f'<line x1="{pad_l}" y1="{axis_y}" x2="{pad_l + pw}" y2="{axis_y}" stroke="#333"/>',
        f'<line x1="{pad_l}" y1="{pad_t}" x2="{pad_l}" y2="{axis_y}" stroke="#333"/>',
        f'<text x="{pad_l - 4}" y="{pad_t + 8}" font-size="11" text-anchor="end">{top:.3g}</text>',
        f'<text x="{pad_l - 4}" y="{axis_y}" font-size="11" text-anchor="end">0</text>',
        f'<text x="{pad_l + pw / 2}" y="{height - 6}" font-size="11" text-anchor="middle">'
        f"sample (0..{max(len(labels) - 1, 0)}); {html.escape(ylabel)}</text>",
    ]
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>'
        + "".join(body)
        + "</svg>"
    )


class _Running:
    """min / max / mean of a modality over the dataset, plus dtype and shape."""

    def __init__(self):
        self.n, self.total, self.count, self.lo, self.hi = 0, 0.0, 0, np.inf, -np.inf
        self.dtype, self.shape = None, None

    def add(self, a: np.ndarray) -> None:
        self.n += 1
        self.dtype, self.shape = str(a.dtype), list(a.shape)
        f = a.astype(np.float64)
        self.total += float(f.sum())
        self.count += f.size
        self.lo, self.hi = min(self.lo, float(f.min())), max(self.hi, float(f.max()))

    def row(self) -> dict:
        return {
            "samples": self.n,
            "dtype": self.dtype,
            "shape": self.shape,
            "min": self.lo,
            "mean": self.total / max(self.count, 1),
            "max": self.hi,
        }


def collect(root: str | Path, progress: Callable[[dict], None] | None = None) -> dict:
    """Everything the report shows, as plain data (also useful on its own)."""
    manifest = read_manifest(root)
    members = set(manifest["members"])
    modalities = [m for m in STAT_MODALITIES if MODALITIES[m][0] in members] + ["meta"]
    running = {m: _Running() for m in modalities if m != "meta"}
    depth_values, depth_ranges, tr_fraction, keys, ior, rough, timings = [], [], [], [], [], [], []
    images, exposures, luma_counts, metas = [], [], np.zeros(256, np.int64), []
    rng = np.random.default_rng(0)
    for sample in iter_samples(root, modalities):
        keys.append(sample["__key__"])
        for m, r in running.items():
            r.add(sample[m])
        if "depth" in sample:
            valid = sample["depth"][sample["depth"] > 0]
            if valid.size > 20000:  # a fixed-size, seeded subsample keeps memory flat on big datasets
                valid = rng.choice(valid, 20000, replace=False)
            depth_values.append(valid)
            depth_ranges.append([float(valid.min()), float(valid.max())] if valid.size else [0.0, 0.0])
        if "mask_tr" in sample:
            tr_fraction.append(float((sample["mask_tr"] > 0).mean()))
        meta = sample["meta"]
        metas.append(meta)
        for o in meta["objects"]:
            for mat in o.get("materials", [o.get("material", {})]):
                if mat.get("transparent"):
                    ior.append(mat.get("ior"))
                    rough.append(mat.get("roughness"))
        timings.append({k: float(v) for k, v in meta.get("timings", {}).items() if isinstance(v, (int, float))})
        exposures.append(istats.exposure_of(meta))
        if "transparent" in sample:
            rgb, scenery = sample["transparent"], istats.scenery_ids(meta)
            images.append(istats.image_stats(rgb, sample.get("mask_tr"), sample.get("mask_obj"), scenery))
            luma_counts += istats.luma_histogram(rgb)
        if progress is not None:
            progress({"event": "sample", "key": sample["__key__"]})
    summary = istats.summarize([{**i, **e} for i, e in zip(images, exposures, strict=False)])  # + median EVs
    return {
        "manifest": manifest,
        "keys": keys,
        "modalities": {m: r.row() for m, r in running.items()},
        "depth_values": np.concatenate(depth_values) if depth_values else np.zeros(0),
        "depth_ranges": depth_ranges,
        "transparent_fraction": tr_fraction,
        "ior": [v for v in ior if v is not None],
        "roughness": [v for v in rough if v is not None],
        "timings": timings,
        "image_stats": images,  # per sample (generator.report.image_stats.image_stats), in `keys` order
        "image_summary": summary,
        "image_checks": istats.check(summary, manifest["recipe"].get("name")),
        "exposures": exposures,  # per sample: meta.json imaging.exposure EVs ({} when not recorded)
        "luma_histogram": luma_counts,
        "scenes": scene_stats.scene_stats(metas),
    }


CSS = """
body { font-family: sans-serif; margin: 24px; color: #222; max-width: 1400px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 13px; } td, th { border: 1px solid #ccc; padding: 3px 8px; }
th { background: #f0f0f0; text-align: left; } img { max-width: 100%; }
.charts { display: flex; flex-wrap: wrap; gap: 12px; } pre { background: #f6f6f6; padding: 10px; font-size: 12px; overflow: auto; }
"""


def _img(uri: str, alt: str, cls: str = "") -> str:
    return f'<img src="{uri}" alt="{html.escape(alt)}" class="{cls}">'


def _svg_img(svg: str, alt: str) -> str:
    return _img(data_uri(svg.encode(), "image/svg+xml"), alt, "chart")


def _table(rows: list[dict], columns: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c, "")
            cells.append(f"<td>{html.escape(f'{v:.4g}' if isinstance(v, float) else str(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _stat_text(name: str, value) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    if name in istats.SHARES:
        return f"{100 * value:.2f} %"
    return f"{value:.3g}" if name == "mean_luma" else f"{value:.2f}"


def _image_section(stats: dict) -> str:
    """Image statistics: medians / p95 against image_stats.THRESHOLDS, the luma histogram, per sample."""
    summary, checks = stats["image_summary"], stats["image_checks"]
    rows = []
    for name, agg in summary.items():
        mine = [c for c in checks if c["statistic"] == name]
        rows.append(
            {
                "statistic": name,
                "samples": agg["n"],
                "median": _stat_text(name, agg["median"]),
                "p95": _stat_text(name, agg["p95"]),
                "target": "; ".join(
                    c["target"] + ("" if c["applies"] else f" (for {', '.join(c['required_of'])})") for c in mine
                ),
                "verdict": ", ".join(istats.verdict(c["passed"]) for c in mine),
            }
        )
    evs = [k for k in istats.EXPOSURE_FIELDS if any(k in e for e in stats["exposures"])]
    per_sample = [
        {"key": key, **{k: _stat_text(k, v) for k, v in row.items()}, **{k: f"{e[k]:+.2f}" for k in evs if k in e}}
        for key, row, e in zip(stats["keys"], stats["image_stats"], stats["exposures"], strict=False)
    ]
    luma = stats["luma_histogram"]
    chart = svg_counts(luma, (0, 255), "luma of the transparent images (Rec. 709 Y')", "8-bit code", width=640)
    columns = ["key", *istats.STATISTICS[:8], *evs]
    exposure_note = (
        "EVs in stops from meta.json <code>imaging.exposure</code> (metered, offset, applied)."
        if evs
        else "meta.json records no exposure (<code>imaging.exposure</code>): no EV column."
    )
    return f"""<h2>Image statistics</h2>
<p>Per transparent image: clipped white = every channel &ge; {istats.CLIP_LEVEL}, clipped any = any channel
&ge; {istats.CLIP_LEVEL}, clipped glass = any channel clipped among the <code>mask_tr</code> pixels, crushed
black = every channel &le; {istats.CRUSH_LEVEL}, glass / object coverage = <code>mask_tr</code> /
<code>mask_obj</code> (without table and marker plate) share of the frame, mean luma = Rec. 709 Y' / 255,
at_255_r/g/b = share of pixels with that channel at 255 (docs/camera.md). {exposure_note}</p>
{_table(rows, ["statistic", "samples", "median", "p95", "target", "verdict"])}
<div class="charts">{_svg_img(chart, "luma histogram")}</div>
{_table(per_sample, columns)}
"""


def render_html(root: str | Path, stats: dict, sheets: list[bytes]) -> str:
    m = stats["manifest"]
    recipe = m["recipe"]
    summary = [
        {"field": "dataset", "value": Target.of(root).source},  # the folder, or the URL
        {"field": "name", "value": recipe["name"]},
        {"field": "samples", "value": f"{m['samples']} of {m['planned_samples']} planned"},
        {"field": "shards", "value": len(m["shards"])},
        {"field": "members", "value": ", ".join(m["members"])},
        {"field": "resolution", "value": f"{recipe['render']['width']}x{recipe['render']['height']}"},
        {"field": "failures", "value": len(m.get("failures", []))},
        {"field": "versions", "value": ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items())},
    ]
    mod_rows = [{"modality": k, **v} for k, v in stats["modalities"].items()]
    stages = sorted({k for t in stats["timings"] for k in t})
    timing_series = {
        k: [t.get(k, 0.0) for t in stats["timings"]] for k in stages if k not in ("render_s",)
    }  # render_s is the sum of the stage timings; keep the stages
    timing_rows = [
        {"key": key, **{k: t.get(k, float("nan")) for k in stages}}
        for key, t in zip(stats["keys"], stats["timings"], strict=True)
    ]
    tr = np.asarray(stats["transparent_fraction"])
    ranges = np.asarray(stats["depth_ranges"]) if stats["depth_ranges"] else np.zeros((0, 2))
    charts = [
        _svg_img(svg_histogram(stats["depth_values"], "depth of valid pixels", "metres"), "depth histogram"),
        _svg_img(svg_histogram(ranges[:, 0], "per-sample nearest depth", "metres", bins=20), "min depth histogram"),
        _svg_img(svg_histogram(ranges[:, 1], "per-sample farthest depth", "metres", bins=20), "max depth histogram"),
        _svg_img(
            svg_histogram(tr, "transparent-area fraction per sample", "mask_tr pixels / image pixels", bins=20),
            "transparent fraction histogram",
        ),
        _svg_img(svg_histogram(stats["ior"], "IOR of transparent materials", "IOR", bins=20), "IOR histogram"),
        _svg_img(
            svg_histogram(stats["roughness"], "roughness of transparent materials", "roughness", bins=20),
            "roughness histogram",
        ),
    ]
    timing_chart = _svg_img(svg_bars(stats["keys"], timing_series, "per-sample timings", "seconds"), "timings")
    sheets_html = "".join(
        _img(data_uri(png, "image/png"), f"contact sheet {i + 1}", "sheet") + "<br>" for i, png in enumerate(sheets)
    )
    means = {k: float(np.mean([t.get(k, 0.0) for t in stats["timings"]])) for k in stages} if stages else {}
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'">
<title>Opacify report: {html.escape(recipe["name"])}</title><style>{CSS}</style></head>
<body>
<h1>Opacify dataset report: {html.escape(recipe["name"])}</h1>
<h2>Summary</h2>{_table(summary, ["field", "value"])}
<h2>Contact sheets</h2>
<p>Per sample: transparent, opaque, instance ids, transparent region (cyan) / opaque parts of transparent
objects (orange), depth (turbo, near = red), normals ((n+1)/2), DoLP / AoLP when present.</p>
{sheets_html}
<h2>Per-modality statistics</h2>{_table(mod_rows, ["modality", "samples", "dtype", "shape", "min", "mean", "max"])}
<h2>Distributions</h2>
<p>Transparent-area fraction: mean {tr.mean() if tr.size else float("nan"):.4f}, min {tr.min() if tr.size else float("nan"):.4f},
max {tr.max() if tr.size else float("nan"):.4f}. Depth of valid pixels: {len(stats["depth_values"])} pixels sampled.</p>
<div class="charts">{"".join(charts)}</div>
{_image_section(stats)}
<h2>Scenes</h2>
<p>Per unique scene: how objects were placed, the set around them (room, materials, lights) and the
objects' poses (tilt of their axis: upright &lt; 15&deg;, lying 90 &plusmn; 15&deg;, inverted &gt; 165&deg;, else leaning).</p>
{_table(scene_stats.rows(stats["scenes"]), ["what", "value"])}
<h2>Timings</h2>
<p>Mean seconds per sample: {html.escape(", ".join(f"{k} {v:.3f}" for k, v in means.items()))}</p>
{timing_chart}
{_table(timing_rows, ["key"] + stages)}
<h2>Recipe</h2><pre>{html.escape(json.dumps(recipe, indent=2))}</pre>
</body></html>
"""


def report(
    root: str | Path,
    out: str | Path,
    max_samples: int = 64,
    sheet_rows: int = 16,
    tile_height: int = 96,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Write the HTML report of dataset ``root`` to ``out``; returns the collected statistics."""
    stats = collect(root, progress)
    sheets, chunk = [], []
    shown = iter_samples(root, dataset_modalities(root))
    for _, sample in zip(range(max_samples), shown, strict=False):  # the first max_samples
        chunk.append(sample)
        if len(chunk) == sheet_rows:
            sheets.append(encode_png(contact_sheet(chunk, tile_height)))
            chunk = []
        if progress is not None:
            progress({"event": "sheet", "key": sample["__key__"]})
    if chunk:
        sheets.append(encode_png(contact_sheet(chunk, tile_height)))
    page = render_html(root, stats, sheets)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    stats["sheets"] = len(sheets)
    return stats
