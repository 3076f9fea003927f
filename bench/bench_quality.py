"""Equal-quality throughput: Cycles time against noise, for a grid of render settings.

    python bench/bench_quality.py [--recipe recipes/quickstart.yaml] [--scenes 3] [--start 0] [--resolution 320x240]
        [--reference-samples 1024] [--samples 16,32,64,128] [--thresholds 0.01,0.05] [--denoise on,off]
        [--min-samples 0] [--denoise-quality high] [--prefilter accurate] [--twin recipe,cheap]
        [--environment-map auto,1024] [--twin-samples same,12] [--twin-threshold same]
        [--twin-prefilter same,fast] [--baseline FILE] [--cold] [--repeat 1] [--recipe-only] [--reference-noise]
        [--reference-cache DIR] [--plot quality.png]

For the first view of N scenes of the recipe it renders a reference once (--reference-samples per
pixel, every pixel, no denoising, a seed other than the sample's so its noise is independent of the
grid's), then the pair at every setting of the grid (the product of the axes: samples, adaptive
noise threshold, denoiser, min samples, denoiser quality and prefilter, the twin's light paths, the
HDR's importance map, the twin's own samples, threshold and prefilter), besides the recipe's own
setting, marked `recipe`, and a --baseline file's render settings (e.g. the recipe's before a
change). Axes left out hold the recipe's own value; --recipe-only renders the recipe's setting alone
(the per-recipe convergence check). A 1-sample pair renders first, untimed: the first pair of a
scene pays for syncing it. --cold times every pair from a freshly built scene instead (Blender
objects and the Cycles sync included), which is what a recipe with one view per scene pays for each
sample. --repeat N renders the grid N times over, round robin, and takes the median time (a shared
machine's speed drifts). Both images are developed with the reference's exposure and tone curve, so
only the noise differs. It prints, per setting, the Cycles seconds per sample (transparent + opaque
image, labels included), samples per hour, the mean samples a glass-image pixel took, and PSNR /
SSIM (luma) against the reference on the whole frame and on mask_tr (the glass) of the transparent
image. With a cheap twin in the grid (or --opaque) the reference renders the metal twin too (so do
the twin's own axes), and the table adds the twin's PSNR on its objects (mask_obj). The Pareto
front's knee (farthest from the chord between its fastest and its best point, both axes normalised)
is marked in the table and in the plot (PNG). --reference-cache keeps the references (keyed by their
scene description) for the next grid of the same recipe. A reference noisier than the setting only
lowers the PSNR it measures (independent noise adds its variance to the error), so the figures are
lower bounds. --reference-noise renders a second reference with another seed: half their squared
difference on the glass is a reference's noise variance, and the extra column takes it off each
setting's glass error.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT)]

from generator.imaging import exposure, tone  # noqa: E402
from generator.labels.masks import make_labels  # noqa: E402
from generator.recipe import LightPaths, Quality, load_recipe  # noqa: E402
from generator.render.base import LABELS, RGB_PAIR  # noqa: E402
from generator.scene import sampling  # noqa: E402
from generator.scene.assets import DatasetStore  # noqa: E402

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
# The metal twin transmits nothing, and reflections of reflections past the fourth are dark on a
# rough metal: the cheap twin's limits, against the glass image's (render.quality.opaque_light_paths).
CHEAP_TWIN = LightPaths(
    max_bounces=6, diffuse_bounces=2, glossy_bounces=4, transmission_bounces=0, transparent_bounces=8
)


def developed(linear: np.ndarray, scale: float, curve: str) -> np.ndarray:
    """Display luma in [0, 1] of a linear image at a fixed exposure scale."""
    return np.clip(tone.tone_map(np.nan_to_num(linear) * scale, curve), 0, 1) @ LUMA


def mse(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    diff = (a - b) if mask is None else (a - b)[mask]
    return float(np.mean(np.square(diff))) if diff.size else 0.0


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, noise: float = 0.0) -> float:
    """PSNR of `a` against the reference `b` (values in [0, 1]), less the reference's own noise
    variance `noise` (independent noise adds its variance to the error); inf where nothing is left."""
    error = mse(a, b, mask) - noise
    return float("inf") if error <= 0 else 10 * np.log10(1.0 / error)


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean SSIM (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, K1 0.01, K2 0.03), over `mask`."""
    c1, c2 = 0.01**2, 0.03**2

    def blur(x):
        return cv2.GaussianBlur(x.astype(np.float64), (11, 11), 1.5)

    mu_a, mu_b = blur(a), blur(b)
    var_a, var_b, cov = blur(a * a) - mu_a**2, blur(b * b) - mu_b**2, blur(a * b) - mu_a * mu_b
    index = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
    return float(index.mean() if mask is None else index[mask].mean()) if index.size else 1.0


def with_render(desc, **changes):
    return desc.model_copy(update={"render": desc.render.model_copy(update=changes)})


def at_resolution(path: str, resolution: str):
    """The recipe at `path`, rendered at WxH ('native': its own size)."""
    base = load_recipe(path)
    data = base.model_dump(mode="json")
    if resolution != "native":
        width, height = map(int, resolution.split("x"))
        data["render"].update(width=width, height=height)
    return type(base).model_validate(data)


def setting(render) -> dict:
    """A recipe's render settings the grid varies: samples, denoise, quality."""
    return {"samples": render.samples, "denoise": render.denoise, "quality": render.quality}


def baseline(path: str, recipe) -> dict:
    """The render settings (samples, denoise, quality) of a baseline file's `render:`, in the recipe."""
    return setting(recipe.with_overrides(render=yaml.safe_load(Path(path).read_text())["render"]).render)


def grid(args, recipe) -> list[tuple[str, dict]]:
    """(name, render changes) per setting: the recipe's own first, then the product of the axes."""
    r = recipe.render
    settings = [("recipe", setting(r))]
    if args.baseline:
        settings.append((f"baseline {Path(args.baseline).stem}", baseline(args.baseline, recipe)))
    if args.recipe_only:
        return settings
    q = r.quality
    axes = itertools.product(
        args.samples,
        args.thresholds,
        args.denoise,
        args.min_samples or [q.min_samples],
        args.denoise_quality or [q.denoise_quality],
        args.prefilter or [q.denoise_prefilter],
        args.twin,
        args.environment_map or [q.environment_map],
        args.twin_samples or [q.opaque_samples],
        args.twin_threshold or [q.opaque_noise_threshold],
        args.twin_prefilter or [q.opaque_denoise_prefilter],
    )
    for samples, threshold, denoise, minimum, dn_quality, prefilter, twin, env_map, *twin_own in axes:
        t_samples, t_threshold, t_prefilter = twin_own
        if minimum > min(samples, t_samples or samples):
            continue
        twin_paths = CHEAP_TWIN if twin == "cheap" else q.opaque_light_paths
        quality = q.model_copy(
            update={
                "noise_threshold": threshold,
                "min_samples": minimum,
                "denoise_quality": dn_quality,
                "denoise_prefilter": prefilter,
                "opaque_light_paths": twin_paths,
                "environment_map": env_map,
                "opaque_samples": t_samples,
                "opaque_noise_threshold": t_threshold,
                "opaque_denoise_prefilter": t_prefilter,
            }
        )
        target = "fixed" if threshold is None else f"<{threshold:g}"
        parts = [f"{samples} spp", target, "dn" if denoise else "raw"]
        parts += [f"min {minimum}"] if minimum != q.min_samples else []
        parts += [f"dn {dn_quality}"] if denoise and dn_quality != q.denoise_quality else []
        parts += [f"prefilter {prefilter}"] if denoise and prefilter != q.denoise_prefilter else []
        parts += ["cheap twin"] if twin == "cheap" else []
        parts += [f"env map {env_map or 'auto'}"] if env_map != q.environment_map else []
        parts += [f"twin {t_samples or samples} spp"] if t_samples != q.opaque_samples else []
        parts += [f"twin <{t_threshold or threshold}"] if t_threshold != q.opaque_noise_threshold else []
        parts += [f"twin prefilter {t_prefilter or prefilter}"] if t_prefilter != q.opaque_denoise_prefilter else []
        name = ", ".join(parts)
        if name not in {n for n, _ in settings}:  # a raw image ignores the denoiser's axes
            settings.append((name, {"samples": samples, "denoise": denoise, "quality": quality}))
    return settings


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the (seconds, psnr) points no other point beats on both, fastest first."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], -points[i][1]))
    front, best = [], -np.inf
    for i in order:
        if points[i][1] > best:
            front.append(i)
            best = points[i][1]
    return front


def knee(points: list[tuple[float, float]]) -> int | None:
    """Index of the Pareto front's knee of (seconds, psnr) points (less time, more PSNR is better)."""
    front = pareto_front(points)
    if len(front) < 3:
        return front[-1] if front else None
    xy = np.array([points[i] for i in front], float)
    xy = (xy - xy.min(0)) / np.maximum(np.ptp(xy, axis=0), 1e-12)
    a, b = xy[0], xy[-1]
    distance = np.abs(np.cross(b - a, xy - a)) / max(float(np.linalg.norm(b - a)), 1e-12)
    return front[int(np.argmax(distance))]


def plot(rows: list[dict], best: int | None, path: Path) -> None:
    """Glass PSNR against seconds per sample, one dot per setting, the knee ringed (OpenCV drawing);
    names only on the front and the recipe's own, where a grid's dots crowd."""
    w, h, pad = 900, 560, 70
    xs, ys = np.array([r["seconds"] for r in rows]), np.array([r["psnr_glass"] for r in rows])
    ys = np.where(np.isfinite(ys), ys, np.nanmax(ys[np.isfinite(ys)]) if np.isfinite(ys).any() else 0)
    x0, x1, y0, y1 = 0.0, xs.max() * 1.05, np.floor(ys.min() - 1), np.ceil(ys.max() + 1)

    def to_px(x, y):
        return int(pad + (x - x0) / (x1 - x0) * (w - 2 * pad)), int(h - pad - (y - y0) / (y1 - y0) * (h - 2 * pad))

    img = np.full((h, w, 3), 255, np.uint8)
    cv2.rectangle(img, (pad, pad), (w - pad, h - pad), (0, 0, 0), 1)
    for k in range(5):
        x, y = x0 + (x1 - x0) * k / 4, y0 + (y1 - y0) * k / 4
        cv2.putText(img, f"{x:.1f}", (to_px(x, y0)[0] - 15, h - pad + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        cv2.putText(img, f"{y:.1f}", (10, to_px(x0, y)[1] + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "Cycles seconds per sample", (w // 2 - 110, h - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, "glass PSNR (dB)", (10, pad - 25), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    named = set(pareto_front(list(zip(xs, ys, strict=True))))
    for i, (row, x, y) in enumerate(zip(rows, xs, ys, strict=True)):
        colour = (0, 0, 200) if row["name"] == "recipe" else (160, 80, 0)
        cv2.circle(img, to_px(x, y), 5, colour, -1)
        if i in named or row["name"] == "recipe":
            at = (to_px(x, y)[0] + 7, to_px(x, y)[1] - 5)
            cv2.putText(img, row["name"], at, cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1)
        if i == best:
            cv2.circle(img, to_px(x, y), 11, (0, 150, 0), 2)
    cv2.imwrite(str(path), img)


def cached_reference(renderer, desc, twin: bool, cache: str | None) -> dict[str, np.ndarray]:
    """The reference's images and masks, from `cache` (a folder) when an earlier run rendered them:
    keyed by the reference's scene description (its set fields: a new optional field keeps the
    key), so a changed recipe or bench renders anew."""
    key = hashlib.sha256(desc.model_dump_json(exclude_none=True).encode()).hexdigest()[:16]
    path = Path(cache or ".") / f"reference-{key}.npz"
    if cache and path.exists():
        with np.load(path) as stored:
            if "opaque" in stored or not twin:
                return dict(stored)
    raw = renderer.render(desc, frozenset({LABELS, RGB_PAIR}) if twin else frozenset({LABELS}))
    labels = make_labels(raw, desc.camera.cam_to_world)
    ref = {"transparent": raw.transparent, "glass": labels["mask_tr"] > 0, "objects": labels["mask_obj"] > 0}
    ref |= {"opaque": raw.opaque} if twin else {}
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **ref)
    return ref


def csv(kind):
    return lambda s: [kind(v) for v in s.split(",")] if s else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default=str(ROOT / "recipes" / "quickstart.yaml"))
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--start", type=int, default=0, help="index of the first scene")
    parser.add_argument("--resolution", default="320x240", help="WxH, or 'native' for the recipe's own")
    parser.add_argument("--reference-samples", type=int, default=1024)
    parser.add_argument("--samples", type=csv(int), default=[16, 32, 64, 128])
    parser.add_argument(
        "--thresholds",
        type=csv(lambda v: None if v == "fixed" else float(v)),
        default=[0.01, 0.05],
        help="adaptive noise thresholds, 'fixed' for every pixel taking all samples",
    )
    parser.add_argument("--denoise", type=csv(lambda v: v == "on"), default=[True, False])
    parser.add_argument("--min-samples", type=csv(int), default=[], help="adaptive minimum (default: the recipe's)")
    parser.add_argument("--denoise-quality", type=csv(str), default=[], help="high,balanced,fast")
    parser.add_argument("--prefilter", type=csv(str), default=[], help="none,fast,accurate")
    parser.add_argument("--twin", type=csv(str), default=["recipe"], help="recipe,cheap: the metal twin's light paths")
    parser.add_argument(
        "--environment-map",
        type=csv(lambda v: None if v == "auto" else int(v)),
        default=[],
        help="widths of the HDR's importance map, 'auto' for Blender's",
    )
    parser.add_argument(
        "--cold", action="store_true", help="every timed pair builds its scene anew, as one view per scene does"
    )
    parser.add_argument(
        "--repeat", type=int, default=1, help="render the grid this many times over, interleaved (timings: median)"
    )
    for flag, kind, what in (
        ("--twin-samples", int, "sample caps (render.quality.opaque_samples)"),
        ("--twin-threshold", float, "noise thresholds"),
        ("--twin-prefilter", str, "denoiser prefilters"),
    ):
        parser.add_argument(
            flag,
            type=csv(lambda v, kind=kind: None if v == "same" else kind(v)),
            default=[],
            help=f"the metal twin's {what}, 'same' for the glass image's",
        )
    parser.add_argument(
        "--baseline",
        help="a YAML file's render settings (samples, denoise, quality) as a further row, e.g. "
        "bench/baselines/quickstart-before-17.yaml",
    )
    parser.add_argument("--opaque", action="store_true", help="measure the metal twin's PSNR too")
    parser.add_argument("--recipe-only", action="store_true", help="the recipe's own setting only")
    parser.add_argument(
        "--reference-noise",
        action="store_true",
        help="a second reference, to take the reference's noise out of the glass PSNR",
    )
    parser.add_argument("--reference-cache", help="folder keeping the references between runs")
    parser.add_argument("--plot", default="quality.png")
    args = parser.parse_args()
    from generator.render.cycles.session import CyclesRenderer  # bpy only when it runs

    recipe = at_resolution(args.recipe, args.resolution)
    width, height = recipe.render.width, recipe.render.height
    settings = grid(args, recipe)
    twin = args.opaque or "cheap" in args.twin or bool(args.twin_samples or args.twin_threshold or args.twin_prefilter)
    metrics = ["seconds", "taken", "psnr", "psnr_glass", "ssim", "ssim_glass"] + ["psnr_twin"] * twin
    metrics += ["psnr_glass_clean"] * args.reference_noise
    totals = {name: {k: [] for k in metrics} for name, _ in settings}
    with tempfile.TemporaryDirectory() as scratch:
        store, renderer = DatasetStore(scratch), CyclesRenderer(scratch)
        needs = frozenset({LABELS, RGB_PAIR})
        for scene in range(args.start, args.start + args.scenes):
            desc = sampling.describe(recipe, sampling.sample_scene(recipe, scene, store), 0)
            fixed = Quality(noise_threshold=None)
            reference_desc = with_render(
                desc, samples=args.reference_samples, denoise=False, quality=fixed, seed=desc.render.seed ^ 1
            )
            ref = cached_reference(renderer, reference_desc, twin, args.reference_cache)
            glass, objects = ref["glass"], ref["objects"]
            white = tone.linear_white(recipe.camera.tone)
            scale = exposure.meter(ref["transparent"], recipe.camera.exposure, 0.0, white)["scale"]
            reference = developed(ref["transparent"], scale, recipe.camera.tone)
            if args.reference_noise:  # a second, independent reference: the two differ by twice the variance
                other_desc = with_render(reference_desc, seed=desc.render.seed ^ 2)
                other = developed(
                    cached_reference(renderer, other_desc, False, args.reference_cache)["transparent"],
                    scale,
                    recipe.camera.tone,
                )
                noise = mse(reference, other, glass) / 2 if glass.any() else 0.0
            renderer.render(with_render(desc, samples=1), needs)  # warm-up: the first pair of a scene syncs it
            for name, change in settings * args.repeat:  # round robin: drift in the machine's speed hits all
                if args.cold:
                    renderer.forget_scene()
                raw = renderer.render(with_render(desc, **change), needs)
                image = developed(raw.transparent, scale, recipe.camera.tone)
                t = totals[name]
                cycles = raw.timings["render_transparent_s"] + raw.timings["render_opaque_s"]
                t["seconds"].append(cycles + (raw.timings["build_s"] if args.cold else 0.0))
                t["taken"].append((raw.samples_taken or {}).get("transparent", {}).get("mean", np.nan))
                t["psnr"].append(psnr(image, reference))
                t["psnr_glass"].append(psnr(image, reference, glass) if glass.any() else np.nan)
                if args.reference_noise:
                    t["psnr_glass_clean"].append(psnr(image, reference, glass, noise) if glass.any() else np.nan)
                t["ssim"].append(ssim(image, reference))
                t["ssim_glass"].append(ssim(image, reference, glass) if glass.any() else np.nan)
                if twin:
                    metal = developed(raw.opaque, scale, recipe.camera.tone)
                    metal_ref = developed(ref["opaque"], scale, recipe.camera.tone)
                    t["psnr_twin"].append(psnr(metal, metal_ref, objects) if objects.any() else np.nan)
            own = totals["recipe"]["psnr_glass"][-1]
            print(f"scene {scene}: {len(settings)} settings rendered; recipe glass PSNR {own:.2f} dB", flush=True)
        renderer.close()
    rows = [
        {"name": name, **{k: float(np.nanmedian(v) if k == "seconds" else np.nanmean(v)) for k, v in t.items()}}
        for name, t in totals.items()
    ]
    best = knee([(r["seconds"], r["psnr_glass"]) for r in rows])
    print(
        f"{Path(args.recipe).name} at {width}x{height}, scenes {args.start}..{args.start + args.scenes - 1}, reference "
        f"{args.reference_samples} spp (fixed, no denoise, independent seed); Cycles time of the pair per sample\n"
    )
    extra = {"psnr_twin": "PSNR twin", "psnr_glass_clean": "PSNR glass, reference noise out"}
    extra = {k: v for k, v in extra.items() if k in metrics}
    head = "| setting | s / sample | samples / h | spp taken | PSNR frame | PSNR glass | SSIM frame | SSIM glass |"
    print(head + "".join(f" {v} |" for v in extra.values()))
    print("| --- " * (8 + len(extra)) + "|")
    for i, r in enumerate(rows):
        mark = " (knee)" if i == best else ""
        print(
            f"| {r['name']}{mark} | {r['seconds']:.2f} | {3600 / r['seconds']:.0f} | {r['taken']:.1f} | "
            f"{r['psnr']:.2f} | {r['psnr_glass']:.2f} | {r['ssim']:.4f} | {r['ssim_glass']:.4f} |"
            + "".join(f" {r[k]:.2f} |" for k in extra),
            flush=True,
        )
    plot(rows, best, Path(args.plot))
    print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
