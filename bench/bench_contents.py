"""Solid contents: what the drop into the vessels places, loses and costs.

    python bench/bench_contents.py --scenes 30 [--recipe recipes/liquids.yaml]

Samples N scenes of the recipe with every procedural vessel holding contents (contents.probability
1) into a scratch folder and checks the stored meshes and poses with tests/contacts.py (trimesh
closest points and containment, not the engine or the FCL separation that placed them): per kind,
the pieces placed and missing (by reason), the deepest interpenetration of a piece into its vessel
or another piece, the largest clearance (a floating piece), the share reaching out of the vessel.
Then it times scene sampling with and without the contents (the same scenes).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from contacts import measure, world_meshes  # noqa: E402

from generator.recipe import CONTENT_KINDS, load_recipe  # noqa: E402
from generator.scene import sampling  # noqa: E402
from generator.scene.assets import DatasetStore  # noqa: E402


def with_contents(recipe, probability: float):
    data = recipe.model_dump(mode="json")
    data["contents"] = {**data["contents"], "probability": probability}
    return type(recipe).model_validate(data)


def run(recipe, n: int, root: Path) -> tuple[dict, list[float]]:
    store, seconds = DatasetStore(root), []
    rows: dict[str, list[dict]] = defaultdict(list)
    missing: dict[str, Counter] = defaultdict(Counter)
    for i in range(n):
        start = time.perf_counter()
        build = sampling.sample_scene(recipe, i, store)
        seconds.append(time.perf_counter() - start)
        objects = {o.id: o for o in build.objects}
        for vessel_id in sorted({o.inside for o in build.objects if o.category in CONTENT_KINDS}):
            pieces = [o for o in build.objects if o.inside == vessel_id and o.category in CONTENT_KINDS]
            meshes, categories = world_meshes([objects[vessel_id], *pieces], root)
            categories[0] = "container"  # the vessel: a support the pieces rest on, not an object
            for piece, m in zip(pieces, measure(meshes, categories), strict=True):
                rows[piece.category].append({**m, "reaches_out": piece.reaches_out})
        for why in build.dropped:
            found = re.search(r": (\d+) (\w+?)s?: (.+)$", why)
            if found and found[2] in CONTENT_KINDS:
                missing[found[2]][found[3]] += int(found[1])
    return {"rows": rows, "missing": missing}, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--recipe", default=str(ROOT / "recipes" / "liquids.yaml"))
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    with tempfile.TemporaryDirectory() as scratch:
        result, with_s = run(with_contents(recipe, 1.0), args.scenes, Path(scratch) / "with")
        _, without_s = run(with_contents(recipe, 0.0), args.scenes, Path(scratch) / "without")
    print(f"{args.scenes} scenes of {Path(args.recipe).name}, every procedural vessel holding contents\n")
    print("| kind | placed | missing (why) | deepest interpenetration | largest clearance | reaching out |")
    print("| --- | --- | --- | --- | --- | --- |")
    for kind in CONTENT_KINDS:
        rows, missing = result["rows"].get(kind, []), result["missing"].get(kind, Counter())
        if not rows and not missing:
            continue
        why = ", ".join(f"{n} {reason}" for reason, n in missing.most_common()) or "none"
        deepest = max((r["penetration"] for r in rows), default=-np.inf)
        clearance = max((r["clearance"] for r in rows), default=0.0)
        print(
            f"| {kind} | {len(rows)} | {sum(missing.values())} ({why}) | "
            f"{'none' if deepest <= 0 else f'{deepest * 1000:.3f} mm'} | {clearance * 1000:.3f} mm | "
            f"{np.mean([r['reaches_out'] for r in rows]) if rows else 0:.0%} |"
        )
    extra = np.array(with_s) - np.array(without_s)
    print(
        f"\nscene sampling: {np.mean(without_s):.2f} s without contents, {np.mean(with_s):.2f} s with "
        f"(+{np.mean(extra):.2f} s per scene, median +{np.median(extra):.2f} s, max +{extra.max():.2f} s)"
    )


if __name__ == "__main__":
    main()
