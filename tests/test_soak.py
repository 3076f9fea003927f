"""Soak: every shipped recipe renders >= 50 views, many per scene, in one long-lived renderer.

Each recipe runs in its own `opacify run` process so that a Cycles crash (e.g. a
segfault with persistent render data after a few views) fails the test instead of pytest. Tiny
images and 1 sample per pixel keep it fast; everything else (outputs, objects, materials, water,
lens, markers, polarization) is the shipped recipe's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify

RECIPES = sorted((Path(__file__).parent.parent / "recipes").glob("*.yaml"))
VIEWS = 50
VIEWS_PER_SCENE = 25  # at least: 2 scenes, a scene change; building scenes (physics, liquids) is not what this tests


def soak_recipe(path: Path) -> dict:
    data = yaml.safe_load(path.read_text())
    data["samples"] = VIEWS
    data["views_per_scene"] = max(data.get("views_per_scene", 1), VIEWS_PER_SCENE)
    data["samples_per_shard"] = 25
    data.setdefault("render", {}).update(width=32, height=24, samples=1)
    quality = data["render"].get("quality", {})
    for field in ("min_samples", "opaque_samples"):  # follow the cap down, as --render-samples does
        if quality.get(field) is not None:
            quality[field] = 1
    if "stokes" in data.get("outputs", []):
        data.setdefault("polarization", {})["samples"] = 1
    return data


def run_soak(recipe: Path, tmp_path: Path, prelude: str = "") -> subprocess.CompletedProcess:
    soak = tmp_path / recipe.name
    soak.write_text(yaml.safe_dump(soak_recipe(recipe)))
    code = f"{prelude}\nimport sys\nfrom generator.cli import main\nsys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, "run", str(soak), "--out", str(tmp_path / "out"), "--progress", "jsonl"],
        capture_output=True,
        text=True,
        timeout=1200,
        cwd=Path(__file__).parent.parent,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
    )


@pytest.mark.render
@pytest.mark.parametrize("recipe", RECIPES, ids=[p.stem for p in RECIPES])
def test_every_shipped_recipe_survives_many_views(recipe, tmp_path):
    proc = run_soak(recipe, tmp_path)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-4000:]}"
    manifest = read_manifest(tmp_path / "out")
    assert manifest["samples"] == VIEWS and manifest["complete"], manifest["failures"]
    assert manifest["failures"] == []
    assert verify(tmp_path / "out") == []
    keys = [k for s in manifest["shards"] for k in s["keys"]]
    assert len(keys) == len(set(keys)) == VIEWS
    scenes = {json.loads(s["meta.json"])["scene_index"] for s in read_samples(tmp_path / "out")}
    assert 1 < len(scenes) <= VIEWS / VIEWS_PER_SCENE  # many views of each built scene, and a scene change


def test_soak_covers_every_recipe_with_several_views_per_scene():
    assert {p.stem for p in RECIPES} >= {
        "quickstart",
        "tabletop",
        "polarization_bottles",
        "depth_completion",
        "marker_plate",
        "underwater_markers",
    }
    for path in RECIPES:
        data = soak_recipe(path)
        assert data["samples"] >= 50 and data["views_per_scene"] >= 3
