"""Does the simulated raw depth fail where a real RealSense fails, and only there?

    python bench/bench_sensor_realism.py                         # depth_completion.yaml, 20 samples, 640x480
    python bench/bench_sensor_realism.py --samples 4 --size 320x240 --models rule
    python bench/bench_sensor_realism.py --real REAL_DIR --fit   # fit the rule model to your own sensor

Renders N samples of a recipe once with real Cycles (the label passes, the depth behind and the far
side of the glass, and the active-stereo IR pair when `stereo` is among --models), keeps those
arrays under WORK/renders (a rerun with the same recipe, size and samples reuses them), then makes
each model's raw depth exactly as a dataset's `depth_raw.png` is made (dataset.encode) and prints,
per model, the median (min-max) over the samples of generator.report.sensor_stats: glass pixels
with no depth, the share of glass returns > 1 cm behind the glass, their median abs. error, holes
on everything else, and the same on the whole frame. The real column is the ClearGrasp real-val
D435 reference (sensor_stats.REAL_D435), or your frames with --real (ClearGrasp's or TransCG's
layout: raw depth, ground-truth depth, transparent mask; generator.benchmark.real reads them).
PASS / FAIL per statistic against the reference's targets; exit status 1 when the recipe's own
model misses one.

--fit searches the rule model's glass response (missing / behind / surface, far_side, mix) for the
settings whose medians come closest to the real ones and prints them as a recipe snippet.
--set key=value overrides a recipe field (dotted, YAML value), e.g. --set sensor_depth.transparent.mix=[0.4,1].
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml
from _snapshot import ROOT, add_work_args, prepare_work


def set_field(data: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    for key in path:
        data = data.setdefault(key, {})
    data[last] = value


def load(args) -> dict:
    data = yaml.safe_load(Path(args.recipe).read_text())
    w, h = (int(x) for x in args.size.split("x"))
    data.setdefault("render", {}).update(width=w, height=h, samples=args.render_samples)
    for item in args.set:
        key, _, value = item.partition("=")
        set_field(data, key, yaml.safe_load(value))
    return data


def render_samples(data: dict, args, work: Path) -> list[dict]:
    """Per sample: desc, labels and the sensor passes (cached under WORK/renders by recipe + size)."""
    from generator.labels.masks import make_labels
    from generator.render.base import DEPTH_BEHIND, IR_PAIR, LABELS
    from generator.scene.assets import DatasetStore
    from generator.scene.description import SceneDescription
    from generator.scene.sampling import describe, sample_scene

    stereo = "stereo" in args.models
    key_data = {k: v for k, v in data.items() if k != "sensor_depth"}
    matching = ("block_size", "uniqueness", "speckle_window", "speckle_range")  # SGBM only: no re-render
    stereo_render = {k: v for k, v in data.get("sensor_depth", {}).get("stereo", {}).items() if k not in matching}
    key_data["stereo"] = stereo_render
    key = hashlib.sha256(json.dumps(key_data, sort_keys=True, default=str).encode()).hexdigest()[:12]
    cache = work / "renders" / key
    cache.mkdir(parents=True, exist_ok=True)
    recipe = with_model(data, "stereo")
    renderer, out, seconds = None, [], {"labels_s": [], "exit_s": [], "ir_s": []}
    try:
        for i in range(args.samples):
            path = cache / f"{i:05d}{'-ir' if stereo else ''}.npz"
            found = [p for p in (cache / f"{i:05d}-ir.npz", path) if p.exists()]  # with the IR pair serves both
            if found:
                z = np.load(found[0], allow_pickle=False)
                desc = SceneDescription.model_validate_json(str(z["desc"]))
                out.append({"desc": desc, **{k: z[k] for k in z.files if k != "desc"}})
                continue
            if renderer is None:
                from generator.render.cycles.session import CyclesRenderer

                renderer = CyclesRenderer(cache, sensor_depth=recipe.sensor_depth)
            scene = i // recipe.views_per_scene
            build = sample_scene(recipe, scene, DatasetStore(cache))
            desc = describe(recipe, build, i % recipe.views_per_scene)
            needs = {LABELS, DEPTH_BEHIND} | ({IR_PAIR} if stereo else set())
            t0 = time.perf_counter()
            raw = renderer.render(desc, frozenset(needs))
            seconds["labels_s"].append(time.perf_counter() - t0)
            seconds["exit_s"].append(raw.timings.get("render_behind_s", 0.0))
            seconds["ir_s"].append(raw.timings.get("render_ir_pair_s", 0.0))
            lab = make_labels(raw, np.array(desc.camera.cam_to_world))
            arrays = {
                "depth": lab["depth"],
                "mask_obj": lab["mask_obj"],
                "mask_tr": lab["mask_tr"],
                "depth_behind": raw.depth_behind,
                "depth_exit": raw.depth_exit,
            }
            if stereo:
                arrays["ir_left"], arrays["ir_right"] = raw.ir_pair
            np.savez_compressed(path, desc=desc.model_dump_json(), **arrays)
            out.append({"desc": desc, **arrays})
            print(f"  rendered sample {i + 1}/{args.samples} ({time.perf_counter() - t0:.1f} s)", flush=True)
    finally:
        if renderer is not None:
            renderer.close()
    if seconds["labels_s"]:
        n = len(seconds["labels_s"])
        print(
            f"render per sample ({n} new): {np.mean(seconds['labels_s']):.2f} s, of it behind + far side "
            f"{np.mean(seconds['exit_s']):.2f} s, IR pair {np.mean(seconds['ir_s']):.2f} s"
        )
    return out


def with_model(data: dict, model: str):
    """The recipe of `data` with sensor_depth.model set to `model`."""
    from generator.recipe import recipe_from_dict

    return recipe_from_dict({**data, "sensor_depth": {**data.get("sensor_depth", {}), "model": model}})


def raw_depth(sample: dict, recipe) -> np.ndarray:
    """The sample's depth_raw.png as the dataset encoder makes it, decoded to metres."""
    import cv2

    from generator.dataset.encode import raw_depth_member

    pair = (sample["ir_left"], sample["ir_right"]) if "ir_left" in sample else None
    raw = SimpleNamespace(ir_pair=pair, depth_behind=sample["depth_behind"], depth_exit=sample["depth_exit"])
    lab = {k: sample[k] for k in ("depth", "mask_obj", "mask_tr")}
    png, meta = raw_depth_member(recipe, sample["desc"], raw, lab)
    counts = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return counts.astype(np.float64) * meta["unit_m"]


def model_stats(samples: list[dict], data: dict, model: str) -> tuple[dict, float]:
    from generator.report.sensor_stats import sensor_stats, summarize

    t0 = time.perf_counter()
    recipe = with_model(data, model)
    rows = [sensor_stats(raw_depth(s, recipe), s["depth"], s["mask_tr"]) for s in samples]
    return summarize(rows), (time.perf_counter() - t0) / max(len(samples), 1)


def real_reference(folder: Path | None):
    from generator.report.sensor_stats import REAL_D435, reference_from_summary, sensor_stats, summarize

    if folder is None:
        return REAL_D435
    from generator.benchmark.real import read_real

    frames = read_real(folder)
    summary = summarize([sensor_stats(f.raw, f.gt, f.mask_tr) for f in frames])
    return reference_from_summary(f"real ({folder.name}, {len(frames)} frames)", summary)


def fit_rule(samples: list[dict], data: dict, reference) -> dict:
    """Grid search of the rule model's glass response: the settings whose glass medians are closest
    to the reference's (distance: each statistic's gap over the width of its target band)."""
    grid = {
        "missing": (0.45, 0.55, 0.65),
        "surface": (0.0, 0.1, 0.2),
        "far_side": (0.5, 0.7, 0.9),
        "mix": ((0.2, 1.0), (0.3, 1.0), (0.5, 1.0)),
    }
    best = None
    base = data.get("sensor_depth", {}).get("transparent", {})
    for missing, surface, far_side, mix in itertools.product(*grid.values()):
        response = {**base, "missing": missing, "surface": surface, "behind": round(1 - missing - surface, 6)}
        response.update(far_side=far_side, mix=list(mix))
        trial = {**data, "sensor_depth": {**data.get("sensor_depth", {}), "transparent": response}}
        summary, _ = model_stats(samples, trial, "rule")
        score = 0.0
        for key in ("glass_holes", "glass_behind", "glass_error_m"):
            low, high = reference.targets[key]
            score += abs(summary[key]["median"] - reference.median[key]) / max(high - low, 1e-9)
        if best is None or score < best[0]:
            best = (score, response, summary)
    print(f"best of {np.prod([len(v) for v in grid.values()])} rule settings (distance {best[0]:.3f}):")
    print(yaml.safe_dump({"sensor_depth": {"transparent": best[1]}}, sort_keys=False, default_flow_style=None))
    return best[2]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", default=str(ROOT / "recipes" / "depth_completion.yaml"))
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--render-samples", type=int, default=8, help="Cycles samples of the RGB image (unused here)")
    ap.add_argument("--models", default="rule,stereo", help="comma-separated: rule, stereo")
    ap.add_argument("--real", type=Path, default=None, help="real frames (ClearGrasp / TransCG layout)")
    ap.add_argument("--fit", action="store_true", help="fit the rule model's glass response to the real frames")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe field")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    add_work_args(ap)
    args = ap.parse_args()
    args.models = [m.strip() for m in args.models.split(",") if m.strip()]
    work, _ = prepare_work(args, "opacify-sensorbench-")
    from generator.report.sensor_stats import format_summary

    data = load(args)
    shipped = data.get("sensor_depth", {}).get("model", "rule")
    reference = real_reference(args.real)
    print(
        f"{platform.node()} ({platform.machine()}), recipe {Path(args.recipe).name}, {args.samples} samples {args.size}"
    )
    samples = render_samples(data, args, work)
    summaries, cost = {}, {}
    for model in args.models:
        summaries[model], cost[model] = model_stats(samples, data, model)
    if args.fit:
        summaries["rule (fitted)"] = fit_rule(samples, data, reference)
    print()
    print("\n".join(format_summary(summaries, reference)))
    print()
    failed = False
    for name, summary in summaries.items():
        verdicts = []
        for row in reference.check(summary):
            ok = {True: "PASS", False: "FAIL", None: "n/a"}[row["passed"]]
            lo, hi = row["target"]
            value = "-" if row["value"] is None else f"{row['value']:.3f}"
            verdicts.append(f"{row['statistic']} {value} in [{lo:.3f}, {hi:.3f}] {ok}")
            failed |= name == shipped and row["passed"] is False
        print(f"{name}{' (the recipe ships it)' if name == shipped else ''}: " + "; ".join(verdicts))
    for model, seconds in cost.items():
        print(f"{model}: raw depth from the passes {seconds * 1000:.0f} ms/sample")
    if args.json:
        args.json.write_text(json.dumps({"summaries": summaries, "cost_s": cost}, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
