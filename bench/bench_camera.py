"""Camera-like pictures of the shipped recipes: clipping, crushed black, coverage, EV.

    python bench/bench_camera.py                                   # every recipes/*.yaml, 50 samples each
    python bench/bench_camera.py --recipes recipes/quickstart.yaml recipes/tabletop.yaml --samples 6 \
        --render-samples 8 --json camera.json

Renders N samples of each recipe at 320x240 (the recipe's other settings kept; `--render-samples`
overrides the Cycles samples for a quick look; only the members the statistics read are written,
unless `--outputs recipe`), reads them back and computes generator.report.image_stats per
transparent image. Prints one row per recipe: median and p95 of the clipped-white share, the
medians of the any-channel clipped share, the clipped share of the glass, the crushed-black share,
glass and object coverage, objects per frame and the metered EV (meta.json imaging.exposure, when
recorded), then PASS / FAIL against the targets (image_stats.THRESHOLDS; glass coverage only
for quickstart, tabletop, depth_completion). Under-water recipes also get each channel's share of
pixels at 255 (no channel may be pinned at white). Exit status 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path

import yaml
from _snapshot import ROOT, add_work_args, prepare_work

SIZE = (320, 240)
STAT_OUTPUTS = ["transparent", "mask_obj", "mask_tr"]  # what image_stats reads


def bench_recipe(data: dict, args) -> dict:
    """Render one recipe's samples into WORK/<name> and return its per-sample statistics."""
    from generator.recipe import recipe_from_dict
    from generator.run.pipeline import run

    data = {**data, "samples": args.samples, "samples_per_shard": min(args.samples, 50)}
    data["render"] = {**data.get("render", {}), "width": SIZE[0], "height": SIZE[1]}
    if args.render_samples:
        data["render"]["samples"] = args.render_samples
    if args.outputs != "recipe":
        data["outputs"] = STAT_OUTPUTS
    folder = args.work / data["name"]
    t0 = time.perf_counter()
    summary = run(recipe_from_dict(data, base_dir=args.recipe_dir), folder, workers=args.workers)
    seconds = time.perf_counter() - t0
    if summary.failed:
        print(f"# {data['name']}: {summary.failed} samples failed: {summary.failures}", file=sys.stderr)
    return {"name": data["name"], "seconds": seconds, "spp": data["render"].get("samples"), **read_back(folder)}


def read_back(folder: Path) -> dict:
    """Per-sample image statistics and recorded EVs of a rendered dataset."""
    from generator.dataset.reader import read_samples
    from generator.image_codecs import decode_png
    from generator.report import image_stats as S

    keys, per_sample = [], []
    for s in read_samples(folder):
        meta = json.loads(s["meta.json"])
        rgb, mask_tr, mask_obj = (decode_png(s[f"{m}.png"]) for m in ("transparent", "mask_tr", "mask_obj"))
        per_sample.append({**S.image_stats(rgb, mask_tr, mask_obj, S.scenery_ids(meta)), **S.exposure_of(meta)})
        keys.append(s["__key__"])
    return {"keys": keys, "per_sample": per_sample, "summary": S.summarize(per_sample)}


def pct(value) -> str:
    return "-" if value is None else f"{100 * value:.2f}"


def num(value, fmt: str = ".1f") -> str:
    return "-" if value is None else format(value, fmt)


HEADER = (
    "| recipe | n | white med % | white p95 % | any med % | glass clip med % | crushed med % "
    "| glass cov med % | obj cov med % | objects med | EV metered med | s/sample | verdict |"
)


def table_row(result: dict) -> str:
    from generator.report import image_stats as S

    s, rows = result["summary"], S.check(result["summary"], result["name"])
    failed = [f"{r['statistic']} {r['aggregate']}" for r in rows if r["passed"] is False]
    ev = s.get("ev_metered", s.get("ev", {})).get("median")
    cells = [
        result["name"],
        str(len(result["per_sample"])),
        pct(s["clipped_white"]["median"]),
        pct(s["clipped_white"]["p95"]),
        pct(s["clipped_any"]["median"]),
        pct(s["clipped_glass"]["median"]),
        pct(s["crushed_black"]["median"]),
        pct(s["glass_coverage"]["median"]),
        pct(s["object_coverage"]["median"]),
        num(s["objects_in_frame"]["median"]),
        num(ev, "+.2f"),
        f"{result['seconds'] / max(len(result['per_sample']), 1):.1f}",
        "FAIL: " + ", ".join(failed) if failed else "PASS",
    ]
    return "| " + " | ".join(cells) + " |"


def channel_rows(result: dict) -> list[str]:
    """Median and p95 share of pixels at 255, per channel."""
    s = result["summary"]
    return [
        f"| {result['name']} | {c} | {pct(s[f'at_255_{c}']['median'])} | {pct(s[f'at_255_{c}']['p95'])} |"
        for c in "rgb"
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipes", type=Path, nargs="+", default=sorted((ROOT / "recipes").glob("*.yaml")))
    ap.add_argument("--samples", type=int, default=50, help="samples per recipe (the targets are stated over 50)")
    ap.add_argument("--render-samples", type=int, default=None, help="Cycles samples (default: the recipe's)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--outputs",
        choices=["stats", "recipe"],
        default="stats",
        help="stats: write only transparent, mask_obj, mask_tr (faster); recipe: the recipe's outputs",
    )
    ap.add_argument("--json", type=Path, default=None, help="write every figure (per sample too) to this file")
    add_work_args(ap)
    args = ap.parse_args()
    if args.samples < 1:
        ap.error(f"--samples must be >= 1, not {args.samples}")
    keep = args.out is not None
    args.work, _ = prepare_work(args, "bench_camera_")
    print(f"# {platform.node()}, {SIZE[0]}x{SIZE[1]}, {args.samples} samples per recipe, work {args.work}")
    print(HEADER)
    print("|" + "---|" * HEADER.count(" | ") + "---|")
    results = []
    for path in args.recipes:
        data = yaml.safe_load(path.read_text())
        args.recipe_dir = path.resolve().parent
        result = bench_recipe(data, args)
        result["underwater"] = bool(data.get("underwater", {}).get("enabled"))
        results.append(result)
        print(table_row(result), flush=True)
    underwater = [r for r in results if r["underwater"]]
    if underwater:
        print("\n| recipe | channel | at 255 med % | at 255 p95 % |\n|---|---|---|---|")
        print("\n".join(line for r in underwater for line in channel_rows(r)))
    if args.json:
        args.json.write_text(json.dumps(figures(results, args), indent=2))
    if not keep:
        shutil.rmtree(args.work, ignore_errors=True)
    return 1 if any(failed(r) for r in results) else 0


def failed(result: dict) -> bool:
    from generator.report import image_stats as S

    return any(r["passed"] is False for r in S.check(result["summary"], result["name"]))


def figures(results: list[dict], args) -> dict:
    from generator.report import image_stats as S

    return {
        "size": list(SIZE),
        "samples": args.samples,
        "render_samples": args.render_samples,
        "outputs": args.outputs,
        "recipes": {r["name"]: {**r, "checks": S.check(r["summary"], r["name"])} for r in results},
    }


if __name__ == "__main__":
    sys.exit(main())
