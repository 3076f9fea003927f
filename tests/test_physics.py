"""Physics placement: PyBullet settles, checked on the stored meshes with trimesh
(tests/contacts.py), not with the engine's contacts; determinism; bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from contacts import SETS, measure, tilt_deg, world_meshes
from scipy.spatial import Delaunay

from generator.recipe import RecipeError, recipe_from_dict
from generator.scene import sampling
from generator.scene.assets import DatasetStore
from generator.scene.layout import physics
from generator.scene.objects.vessels import make_vessel

TABLE = [physics.Box((0.5, 0.5, physics.TABLE_DEPTH / 2), trimesh.transformations.translation_matrix([0, 0, -0.25]))]
ROOT = Path(__file__).parent.parent


def _inside(pieces, point) -> bool:
    return any(Delaunay(p.vertices).find_simplex(point) >= 0 for p in pieces)


@pytest.mark.slow
def test_convex_pieces_keep_a_cup_open_and_its_wall_solid():
    cup = make_vessel("cup", np.random.default_rng(0), height=0.1, wall_thickness=0.004).mesh
    pieces = physics.convex_pieces(cup, sectors=physics.SECTORS)
    assert not _inside(pieces, [0, 0, 0.09]), "the opening must stay open (no invisible lid)"
    ring = cup.vertices[np.abs(cup.vertices[:, 2] - 0.05) < 0.004]
    outer = np.hypot(ring[:, 0], ring[:, 1]).max()
    assert _inside(pieces, [outer - 0.001, 0.0, 0.05]), "a point inside the 4 mm wall is inside a piece"
    single = physics.convex_pieces(cup, sectors=1)
    assert _inside(single, [0, 0, 0.09])  # slices alone close the opening: why vessels get wedges


def test_a_box_settles_flat_on_the_table():
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.02])
    rotation = physics.uniform_rotation(np.random.default_rng(3))
    out = physics.settle([[physics.hull(box.vertices)]], [rotation], [np.zeros(2)], TABLE)
    assert out.problems == [None] and out.settled
    world = trimesh.transform_points(box.vertices, out.poses[0])
    assert abs(world[:, 2].min()) < 3e-4, "resting on the table top (margin 0.1 mm)"
    up = np.abs(out.poses[0][:3, :3].T @ [0, 0, 1])
    assert up.max() > np.cos(np.radians(1)), "a face down, not an edge"


def test_objects_off_the_table_and_explosions_are_reported():
    box = [physics.hull(trimesh.creation.box(extents=[0.05] * 3).vertices)]
    out = physics.settle([box, box], [np.eye(3)] * 2, [np.zeros(2), np.array([0.8, 0])], TABLE)
    assert out.problems == [None, "fell off the table"] and out.poses[1] is None
    # a body faster than max_speed is dropped as exploding (here: one falling past the edge)
    fast = physics.settle([box], [np.eye(3)], [np.array([0.8, 0])], TABLE, max_speed=0.5)
    assert fast.problems[0].startswith("exploded (moved at")


def _recipe(mode: str, **placement):
    return recipe_from_dict(
        {
            "seed": 5,
            "transparent": {"count": [3, 5], "height": [0.06, 0.16]},
            "distractors": {"count": [2, 3]},
            "placement": {"mode": mode, **placement},
        }
    )


def _scenes(recipe, n: int, root: Path):
    store = DatasetStore(root)
    return [sampling.sample_scene(recipe, i, store) for i in range(n)]


@pytest.mark.slow
def test_settled_objects_touch_without_interpenetrating(tmp_path):
    """The contact checks (tests/contacts.py) on drop and pile scenes (bench/bench_physics.py runs 50 of each)."""
    rows = {}
    for mode, extra in (("drop", {}), ("pile", {"container": {"probability": 0.5}})):
        rows[mode] = []
        for build in _scenes(_recipe(mode, **extra), 3, tmp_path / mode):
            meshes, categories = world_meshes(build.objects, tmp_path / mode)
            measured = measure(meshes, categories)
            tilts = [tilt_deg(o.object_to_world) for o in build.objects if o.category not in SETS]
            rows[mode] += [{**m, "tilt": t} for m, t in zip(measured, tilts, strict=True)]
            assert build.placement["mode"] == mode
    for mode, objects in rows.items():
        assert len(objects) >= 12
        assert max(o["penetration"] for o in objects) <= 1e-3, f"{mode}: objects interpenetrate"
        assert max(o["clearance"] for o in objects) <= 1e-3, f"{mode}: an object floats"
    touching = np.mean([o["touches_object"] for o in rows["pile"]])
    assert touching >= 0.3, f"pile: only {touching:.0%} of the objects touch another object"
    tilts = np.array([o["tilt"] for o in rows["drop"]])
    assert np.any(tilts < 15) and np.any(np.abs(tilts - 90) < 15), "drop: upright and lying objects"
    leaning = [o for o in rows["drop"] + rows["pile"] if 15 < o["tilt"] < 75 and o["touches_object"]]
    assert leaning, "objects leaning on others"


@pytest.mark.slow
def test_same_seed_gives_byte_identical_descriptions(tmp_path):
    recipe = _recipe("pile", container={"probability": 1.0})
    first = [sampling.describe(recipe, b, 0).model_dump_json() for b in _scenes(recipe, 2, tmp_path / "a")]
    again = [sampling.describe(recipe, b, 0).model_dump_json() for b in _scenes(recipe, 1, tmp_path / "b")]
    assert first[:1] == again  # in this process again: nothing the first settles left behind changes it
    code = (
        "import sys, json; sys.path.insert(0, 'tests'); from test_physics import _recipe, _scenes; "
        "from generator.scene import sampling; from pathlib import Path; "
        "r = _recipe('pile', container={'probability': 1.0}); "
        "print(json.dumps([sampling.describe(r, b, 0).model_dump_json() for b in _scenes(r, 2, Path(sys.argv[1]))]))"
    )
    other = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "c")], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert json.loads(other.stdout) == first, "another process must settle the same poses"
    assert json.loads(first[0])["placement"]["container"] in ("tray", "bin", "box")


def test_rest_mode_descriptions_have_no_placement_record(tmp_path):
    recipe = recipe_from_dict({"seed": 5})
    described = json.loads(sampling.describe(recipe, _scenes(recipe, 1, tmp_path)[0], 0).model_dump_json())
    assert "placement" not in described  # rest-mode datasets stay byte-identical to before physics


@pytest.mark.parametrize(
    "placement, markers, field",
    [
        ({"container": {"probability": 0.5}}, False, "placement.container.probability"),
        ({"mode": "drop", "container": {"probability": 0.5}}, True, "placement.container.probability"),
        ({"mode": "heap"}, False, "placement.mode"),
        ({"mode": "drop", "max_seconds": 0}, False, "placement.max_seconds"),
        ({"mode": "pile", "container": {"kinds": []}}, False, "placement.container.kinds"),
    ],
)
def test_bad_placement_settings_name_the_field(placement, markers, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"placement": placement, "markers": {"enabled": markers}})
    assert field in [p[0] for p in err.value.problems], err.value
