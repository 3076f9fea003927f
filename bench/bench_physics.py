"""Physics placement: contact quality of settled scenes, pose shares, and what physics
costs next to a render.

    python bench/bench_physics.py --scenes 50 [--recipe recipes/clutter.yaml] [--render-samples 2]

For each mode (drop, pile with containers) it settles N scenes of the recipe into a scratch
dataset folder and checks the stored meshes and poses with tests/contacts.py (trimesh closest
points and containment, not the engine): deepest interpenetration, largest clearance to the
nearest surface, share of objects touching another object, upright / lying / leaning shares.
Then it times scene building with and without physics on the quickstart recipe and, with
--render-samples, renders that many quickstart samples to compare physics with a sample's render.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from contacts import SETS, measure, tilt_deg, world_meshes  # noqa: E402

from generator.recipe import load_recipe  # noqa: E402
from generator.report.scene_stats import pose_class  # noqa: E402
from generator.scene import sampling  # noqa: E402
from generator.scene.assets import DatasetStore, NamingStore  # noqa: E402


def with_placement(recipe, **placement):
    data = recipe.model_dump(mode="json")
    data["placement"] = {**data["placement"], **placement}
    return type(recipe).model_validate(data)


def settle_scenes(recipe, n: int, root: Path) -> dict:
    store, rows, dropped, seconds, containers = DatasetStore(root), [], [], [], 0
    for i in range(n):
        start = time.perf_counter()
        build = sampling.sample_scene(recipe, i, store)
        seconds.append(time.perf_counter() - start)
        meshes, categories = world_meshes(build.objects, root)
        tilts = [tilt_deg(o.object_to_world) for o in build.objects if o.category not in SETS]
        rows += [{**m, "tilt": t} for m, t in zip(measure(meshes, categories), tilts, strict=True)]
        dropped += build.dropped
        containers += build.placement["container"] is not None
    classes = [pose_class(r["tilt"], r["touches_object"]) for r in rows]
    return {
        "objects": len(rows),
        "dropped": dropped,
        "containers": containers,
        "max_penetration_mm": 1000 * max(r["penetration"] for r in rows),
        "max_clearance_mm": 1000 * max(r["clearance"] for r in rows),
        "over_1mm": sum(r["penetration"] > 1e-3 or r["clearance"] > 1e-3 for r in rows),
        "touching": float(np.mean([r["touches_object"] for r in rows])),
        "shares": {c: classes.count(c) / len(classes) for c in ("upright", "lying", "leaning", "tilted", "inverted")},
        "scene_s": float(np.mean(seconds)),
    }


def build_seconds(recipe, n: int) -> float:
    store = NamingStore()
    start = time.perf_counter()
    for i in range(n):
        sampling.sample_scene(recipe, i, store)
    return (time.perf_counter() - start) / n


def render_seconds(recipe, samples: int) -> float:
    from generator.run.pipeline import run

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        summary = run(recipe.with_overrides(samples=samples), Path(out))
        assert summary.failed == 0, summary.failures
        return (time.perf_counter() - start) / samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--recipe", default=str(ROOT / "recipes/clutter.yaml"))
    parser.add_argument("--render-samples", type=int, default=0, help="quickstart samples to render for the cost ratio")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    print(f"# physics placement, {args.scenes} scenes per mode of {Path(args.recipe).name}\n")
    print(
        "| mode | objects | dropped | containers | max interpenetration | max clearance | > 1 mm | touching "
        "| upright | lying | leaning | tilted | inverted | s/scene |"
    )
    print("| --- | " + "--- | " * 13)
    for mode, container in (("drop", 0.0), ("pile", 0.5)):
        with tempfile.TemporaryDirectory() as root:
            r = settle_scenes(
                with_placement(recipe, mode=mode, container={"probability": container}), args.scenes, Path(root)
            )
        s = r["shares"]
        print(
            f"| {mode} | {r['objects']} | {len(r['dropped'])} | {r['containers']} | {r['max_penetration_mm']:.3f} mm "
            f"| {r['max_clearance_mm']:.3f} mm | {r['over_1mm']} | {r['touching']:.0%} | {s['upright']:.0%} "
            f"| {s['lying']:.0%} | {s['leaning']:.0%} | {s['tilted']:.0%} | {s['inverted']:.0%} | {r['scene_s']:.2f} |"
        )
        for reason in r["dropped"]:
            print(f"    dropped: {reason}")
    quick = load_recipe(ROOT / "recipes/quickstart.yaml")
    rest, drop = build_seconds(quick, 20), build_seconds(with_placement(quick, mode="drop"), 20)
    print(f"\nquickstart scene build: rest {rest:.3f} s, drop {drop:.3f} s -> physics {drop - rest:.3f} s per scene")
    if args.render_samples:
        render = render_seconds(quick, args.render_samples)
        print(f"quickstart render: {render:.2f} s per sample -> physics is {(drop - rest) / render:.1%} of it")


if __name__ == "__main__":
    main()
