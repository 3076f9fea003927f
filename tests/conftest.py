"""Shared fixtures and the test tiers.

Render fixtures use the real bpy / Cycles (or Mitsuba) at tiny sizes, once per session or module. A
fixture defined with `render_fixture` marks every test that uses it, directly or through other
fixtures, as `render`; tests that render themselves carry `@pytest.mark.render`. Tests that need no
engine but take seconds (physics settles, subprocess CLIs, kill harnesses) carry `slow`.
`make test-fast` (`-m "not render and not slow"`) runs the rest, on `synthetic` datasets
(tests/synthetic.py) where they need one. A test outside the render tier that starts Cycles or
Mitsuba in this process fails and says so; renders in subprocesses (`opacify run`, worker pools) are
not seen: mark those tests by hand.

`render_tiny` datasets are rendered once per recipe and code version and kept under .test-cache/ (or
$OPACIFY_TEST_CACHE): the pytest-xdist workers of one run share them, and a later run of the same
code reuses them. The key hashes the recipe, the package's and the shipped assets' files and the
engines' versions, so any change to what renders gives a fresh render.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from filelock import FileLock

from generator.dataset.reader import read_samples
from generator.image_codecs import decode_png, read_exr_bytes
from generator.recipe import recipe_from_dict

# tests/faults/sitecustomize.py: with OPACIFY_TEST_ABORT_KEYS set, processes that have this first on
# PYTHONPATH abort right before rendering the named samples (a crashing Blender).
FAULTS_PYTHONPATH = os.pathsep.join(
    [str(Path(__file__).parent / "faults"), *filter(None, [os.environ.get("PYTHONPATH")])]
)


def abort_env(*keys: str) -> dict:
    """Environment variables that make every renderer process of a run abort on `keys`."""
    return {"PYTHONPATH": FAULTS_PYTHONPATH, "OPACIFY_TEST_ABORT_KEYS": ",".join(keys)}


# a 4x4 ArUco pose plate (recipe `markers:`), for the marker and under-water tests
PLATE = {
    "enabled": True,
    "dictionary": "DICT_4X4_50",
    "rows": 4,
    "cols": 4,
    "size_m": 0.05,
    "spacing_m": 0.012,
    "margin_m": 0.012,
    "pixels_per_bit": 10,
}


TINY = {
    "name": "tiny",
    "seed": 7,
    "samples": 3,
    "views_per_scene": 2,
    "samples_per_shard": 2,
    "render": {"width": 96, "height": 72, "samples": 4},
    "camera": {"distance": [0.45, 0.6], "elevation_deg": [30, 55], "focal_mm": [30, 35]},
    "transparent": {"count": [2, 3], "decorations": {"cap": 0.8, "label": 0.8, "block": 0.8}},
    "distractors": {"count": [1, 2]},
}


RENDER_FIXTURES: set[str] = set()  # names of the fixtures that render (render_fixture)


def render_fixture(*args, **kwargs):
    """`pytest.fixture` for a fixture that renders with Cycles or Mitsuba: its tests are marked `render`."""

    def define(func):
        RENDER_FIXTURES.add(func.__name__)
        return pytest.fixture(*args, **kwargs)(func)

    return define


# the longest files first (seconds on 2 cores): pytest-xdist hands files out in collection order, and
# one that starts last would finish alone
LONGEST_FIRST = ["test_soak.py", "test_contents.py", "test_hostile_runs.py", "test_coco.py", "test_ray.py"]
LONGEST_FIRST += ["test_faults.py", "test_physics.py", "test_liquids.py", "test_markers.py", "test_render.py"]


def pytest_collection_modifyitems(items):
    for item in items:
        if RENDER_FIXTURES.intersection(getattr(item, "fixturenames", ())):  # the fixture closure
            item.add_marker(pytest.mark.render)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order stays


@pytest.fixture(autouse=True)
def _engines_only_in_the_render_tier(request, monkeypatch):
    """Outside the render tier, creating a Cycles or Mitsuba renderer (generator.render.base.create,
    what every run uses) fails the test: the fast tier stays fast when a new test forgets its marker."""
    if request.node.get_closest_marker("render") is not None:
        return
    from generator.render import base

    create = base.create

    def refuse_engines(name, *args, **kwargs):
        if name in ("cycles", "mitsuba"):
            pytest.fail(f"{request.node.nodeid} renders with {name}: mark it `render` (or use a render_fixture)")
        return create(name, *args, **kwargs)

    monkeypatch.setattr(base, "create", refuse_engines)


def tiny_recipe(**overrides):
    data = json.loads(json.dumps(TINY))
    for key, value in overrides.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return recipe_from_dict(data)


ROOT = Path(__file__).parent.parent
FIXTURE_CACHE = Path(os.environ.get("OPACIFY_TEST_CACHE") or ROOT / ".test-cache")


@functools.cache
def code_version() -> str:
    """A digest of everything a render depends on besides its recipe: the package's files, the shipped
    assets and the engines' versions."""
    digest = hashlib.sha256()
    files = [p for d in ("generator", "assets") for p in sorted((ROOT / d).rglob("*")) if p.is_file()]
    for path in (p for p in files if "__pycache__" not in p.parts):
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes())
    for package in ("bpy", "mitsuba", "numpy", "trimesh"):
        digest.update(f"{package}=={importlib.metadata.version(package)}".encode())
    return digest.hexdigest()[:16]


def pytest_sessionstart(session):
    """Renders of other code versions are dropped (by the controller, not by each xdist worker)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None and FIXTURE_CACHE.is_dir():
        for old in FIXTURE_CACHE.iterdir():
            if old.name != code_version():
                shutil.rmtree(old, ignore_errors=True)


def render_tiny(recipe, out: Path):
    """Render `recipe` into `out` with the real pipeline: (recipe, folder, decoded samples). Rendered once
    per recipe and code version (FIXTURE_CACHE), under a lock, then copied: a test may change its copy."""
    from generator.run.pipeline import run

    key = hashlib.sha256(recipe.model_dump_json().encode()).hexdigest()[:16]
    cached = FIXTURE_CACHE / code_version() / key
    cached.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(f"{cached}.lock"):
        if not cached.is_dir():
            fresh = cached.with_name(f"{key}.rendering")
            shutil.rmtree(fresh, ignore_errors=True)
            summary = run(recipe, fresh)
            assert summary.failed == 0, summary.failures
            fresh.rename(cached)  # whole or absent: an interrupted render is not reused
    shutil.copytree(cached, out, dirs_exist_ok=True)
    return recipe, out, [decode(s) for s in read_samples(out)]


@render_fixture(scope="session")
def rendered(tmp_path_factory):
    """A tiny dataset rendered with the real pipeline: (recipe, folder, decoded samples)."""
    recipe = tiny_recipe()
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered"))


@render_fixture(scope="session")
def rendered_clutter(tmp_path_factory):
    """The tiny recipe with physics placement: piled into a container, rendered like `rendered`."""
    recipe = tiny_recipe(placement={"mode": "pile", "container": {"probability": 1.0}}, distractors={"count": [2, 3]})
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered_clutter"))


@render_fixture(scope="session")
def rendered_room(tmp_path_factory):
    """The tiny recipe in a room (library table, walls, floor, a user PBR set, lights), objects
    dropped: rendered like `rendered`."""
    from pbr_files import write_pbr_set

    pbr = write_pbr_set(tmp_path_factory.mktemp("pbr")).parent
    recipe = tiny_recipe(
        placement={"mode": "drop"},
        table={"size": [0.8, 1.0], "surface": "library"},
        room={"enabled": True, "size": [2.5, 3.0], "window_probability": 1.0, "shelf_probability": 1.0},
        lights={"count": [1, 2]},
        surfaces={"pbr_folders": [str(pbr)], "pbr_probability": 0.5},
    )
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered_room"))


@render_fixture(scope="session")
def rendered_liquids(tmp_path_factory):
    """The tiny recipe with every vessel holding liquid and the mask_content output; a
    fixed exposure, so a render of the same scenes without the liquid is comparable pixel by pixel."""
    recipe = tiny_recipe(
        camera={"exposure": {"mode": "fixed"}},
        liquids={"probability": 1.0, "fill": [0.4, 0.9], "bubbles": [5, 20]},
        transparent={"kinds": ["cup", "beaker", "jar", "bottle", "wine_glass", "vase"]},
        outputs=["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal"]
        + ["mask_content", "depth_content", "depth_empty"],
    )
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered_liquids"))


@render_fixture(scope="session")
def rendered_contents(tmp_path_factory):
    """The tiny recipe with solid contents in every open vessel (pills, beans, pebbles, spoons) and
    liquid around them in some, seen from above, with the content outputs."""
    recipe = tiny_recipe(
        camera={"elevation_deg": [45, 65]},
        contents={"probability": 1.0},
        liquids={"probability": 0.6, "fill": [0.3, 0.8]},
        transparent={"kinds": ["cup", "beaker", "jar", "vase"], "decorations": {"cap": 0.0}, "height": [0.1, 0.16]},
        outputs=["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal"]
        + ["mask_content", "depth_content", "depth_empty"],
    )
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered_contents"))


@render_fixture(scope="session")
def rendered_per_object(tmp_path_factory):
    """The tiny recipe with the per-object passes (each object alone: amodal masks and depths)."""
    recipe = tiny_recipe(
        samples=2, views_per_scene=2, outputs=["transparent", "mask_obj", "mask_tr", "depth", "per_object"]
    )
    return render_tiny(recipe, tmp_path_factory.mktemp("rendered_per_object"))


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """The same tiny recipe's dataset with z-buffer pixels instead of Cycles' (tests/synthetic.py),
    shaped like `rendered`; for the tests that need a dataset, not a renderer."""
    from synthetic import write_dataset

    recipe = tiny_recipe()
    out = write_dataset(recipe, tmp_path_factory.mktemp("synthetic"))
    return recipe, out, [decode(s) for s in read_samples(out)]


@pytest.fixture(scope="session", params=["synthetic", pytest.param("rendered", marks=pytest.mark.render)])
def tiny_dataset(request):
    """`synthetic`, and (in the render tier) `rendered`: a reader or exporter tested on both checks its
    logic on known content without Blender and still meets what the real renderer writes."""
    return request.getfixturevalue(request.param)


def decode(sample: dict) -> dict:
    """Raw webdataset sample -> numpy arrays and parsed meta."""
    out = {"__key__": sample["__key__"], "meta": json.loads(sample["meta.json"])}
    for name in ("transparent", "opaque", "mask_obj", "mask_tr", "mask_content"):
        if f"{name}.png" in sample:
            out[name] = decode_png(sample[f"{name}.png"])
    for name in ("depth", "depth_content", "depth_empty"):
        if f"{name}.exr" in sample:
            out[name] = read_exr_bytes(sample[f"{name}.exr"])["Z"]
    if "normal.exr" in sample:
        n = read_exr_bytes(sample["normal.exr"])
        out["normal"] = np.stack([n[c] for c in "XYZ"], axis=-1)
    return out
