"""Framing (recipe camera.framing): distance from the bounding sphere and a target fill, views
redrawn until enough is in view, the record on the camera; checked with our own pinhole maths
(tests/raycast.py) and, in the render tier, against the ray cast of a real framed render."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import PLATE, decode, tiny_recipe
from raycast import cast as ray_cast
from raycast import world_to_pixels

from generator.recipe import RecipeError
from generator.rng import Stream, rng_for
from generator.scene.assets import NamingStore
from generator.scene.description import Camera
from generator.scene.sampling import describe, sample_camera, sample_scene
from generator.scene.view.camera import intrinsics, look_at

PINHOLE = {"look_at_jitter": 0.0, "distance": [0.05, 100.0], "distortion": {"model": "none"}}
MARKER_SCENE = {"markers": PLATE, "transparent": {"count": [2, 2], "height": [0.05, 0.08]}}


def cameras(recipe, scenes=3):
    """[(build, view index, camera)] of the first `scenes` scenes."""
    out = []
    for s in range(scenes):
        build = sample_scene(recipe, s, NamingStore())
        out += [(build, v, sample_camera(recipe, build, v)) for v in range(recipe.views_per_scene)]
    return out


def framed(fill=(0.3, 0.7), *, scene=None, min_visible=0.0, min_markers=0, max_redraws=20, **camera):
    """The tiny recipe with framing on (`camera` fields and `scene`'s top-level sections merged in)."""
    limits = {"min_visible": min_visible, "min_markers": min_markers, "max_redraws": max_redraws}
    return tiny_recipe(camera={**camera, "framing": {"fill": fill, **limits}}, **(scene or {}))


def sphere_share(camera: Camera, centre, radius) -> float:
    """Image-height share of the projected sphere, from dense points on its surface (pinhole)."""
    points = trimesh.creation.icosphere(subdivisions=5, radius=radius).vertices + centre
    uv, _ = world_to_pixels(np.array(camera.K), np.array(camera.cam_to_world), points)
    return float((uv[:, 1].max() - uv[:, 1].min()) / camera.height)


# ------------------------------------------------------------------------------------ framing off


def _old_camera(recipe, build, view):
    """The camera as sample_camera drew it before framing existed, re-implemented draw by draw."""
    rng = rng_for(recipe.seed, build.scene_index, view, Stream.VIEW)
    c, r = recipe.camera, recipe.render

    def uniform(lo_hi):
        return float(rng.uniform(*lo_hi)) if lo_hi[0] < lo_hi[1] else float(lo_hi[0])

    centre = build.bounds.mean(0)
    target = centre + rng.normal(0, c.look_at_jitter, 3) if c.look_at_jitter > 0 else centre
    distance = uniform(c.distance)
    el, az = np.radians(uniform(c.elevation_deg)), np.radians(uniform(c.azimuth_deg))
    eye = target + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    focal = uniform(c.focal_mm)
    return focal, intrinsics(r.width, r.height, focal, c.sensor_width_mm).tolist(), look_at(eye, target).tolist()


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"markers": PLATE, "camera": {"distortion": {"model": "opencv", "coeffs": [-0.12, 0.03, 0.0005, -0.0005]}}},
        {"underwater": {"enabled": True}, "camera": {"look_at_jitter": 0.0}},
    ],
    ids=["tiny", "markers+distortion", "underwater"],
)
def test_without_fill_cameras_are_the_old_draws(overrides):
    recipe = tiny_recipe(**overrides)
    assert recipe.camera.framing.fill is None
    for build, view, camera in cameras(recipe):
        assert (camera.focal_mm, camera.K, camera.cam_to_world) == _old_camera(recipe, build, view)
        assert camera.framing is None and "framing" not in camera.model_dump()


def test_minimums_without_fill_keep_the_first_draw_when_met():
    """min_visible alone redraws old-style views: a view that meets it is the old camera, plus a record."""
    plain = tiny_recipe()
    strict = tiny_recipe(camera={"framing": {"min_visible": 0.01}})
    for (_, _, a), (_, _, b) in zip(cameras(plain), cameras(strict), strict=True):
        assert b.framing.met and b.framing.redraws == 0 and b.framing.fill is None
        assert b.model_copy(update={"framing": None}) == a


# ------------------------------------------------------------------------------------ fill


def test_fill_achieved_is_the_drawn_fill():
    recipe = framed(fill=(0.2, 0.9), **PINHOLE)
    for build, _, camera in cameras(recipe, scenes=4):
        f = camera.framing
        assert not f.clamped and f.met and f.kept == 0
        assert f.fill_achieved == pytest.approx(f.fill, rel=1e-4)
        centre, radius = build.sphere
        measured = sphere_share(camera, centre, radius)
        assert measured == pytest.approx(f.fill, rel=0.02), "projected sphere height / image height"
        assert f.distance == pytest.approx(np.linalg.norm(np.array(camera.cam_to_world)[:3, 3] - centre))


def test_fill_through_a_distorted_lens_is_a_share_of_pixels():
    """With lens distortion the fill is measured in distorted pixels (cv2.projectPoints), not tangents."""
    import cv2

    coeffs = [-0.25, 0.05, 0.0, 0.0]
    recipe = framed(fill=(0.75, 0.95), **{**PINHOLE, "distortion": {"model": "opencv", "coeffs": coeffs}})
    for build, _, camera in cameras(recipe, scenes=2):
        centre, radius = build.sphere
        points = trimesh.creation.icosphere(subdivisions=5, radius=radius).vertices + centre
        w2c = np.linalg.inv(np.array(camera.cam_to_world))
        rvec, _ = cv2.Rodrigues(w2c[:3, :3])
        uv, _ = cv2.projectPoints(points, rvec, w2c[:3, 3], np.array(camera.K), np.array(coeffs))
        share = (uv[:, 0, 1].max() - uv[:, 0, 1].min()) / camera.height
        assert share == pytest.approx(camera.framing.fill, rel=0.02)
        assert sphere_share(camera, centre, radius) > 1.02 * share  # barrel: the pinhole share is larger


def test_look_at_is_the_sphere_centre_of_objects_and_plate():
    recipe = framed(fill=(0.5, 0.5), scene=MARKER_SCENE, **PINHOLE)
    for build, _, camera in cameras(recipe, scenes=2):
        centre, radius = build.sphere
        c2w = np.array(camera.cam_to_world)
        to_centre = centre - c2w[:3, 3]
        assert np.allclose(to_centre / np.linalg.norm(to_centre), c2w[:3, 2], atol=1e-9), "aimed at the centre"
        plate = np.array(build.markers["plate_size_m"]) / 2
        p2w = np.array(build.markers["plate_to_world"])
        corners = np.array([[x, y, 0.0] for x in (-plate[0], plate[0]) for y in (-plate[1], plate[1])])
        inside = np.linalg.norm(corners @ p2w[:3, :3].T + p2w[:3, 3] - centre, axis=1)
        assert np.all(inside <= radius + 1e-9), "the plate is in the framed sphere"
        assert np.all(np.linalg.norm(build.glass_points - centre, axis=1) <= radius + 1e-9)


def test_clamped_distance_is_recorded():
    """fill 0.9 from 10-12 m away cannot be had: the distance is clamped, every draw misses the fill,
    the redraws stop at max_redraws, met is false (and a warning says so)."""
    recipe = framed(fill=(0.9, 0.9), distance=[10.0, 12.0], max_redraws=4)
    with pytest.warns(RuntimeWarning, match="camera.framing"):
        views = cameras(recipe, scenes=2)
    for _, _, camera in views:
        f = camera.framing
        assert f.clamped and not f.met and f.redraws == 4
        assert f.distance == pytest.approx(10.0) and f.fill_achieved < 0.2


def test_slightly_clamped_fill_inside_the_range_is_met():
    """A fill whose distance is clamped a little is kept when its achieved fill stays in the range."""
    free = framed(fill=(0.2, 0.9), **PINHOLE)
    build = sample_scene(free, 0, NamingStore())
    first = sample_camera(free, build, 0).framing
    d = 1.01 * first.distance
    near = sample_camera(framed(fill=(0.2, 0.9), **{**PINHOLE, "distance": [d, d]}), build, 0).framing
    assert near.clamped and near.met and near.redraws == 0 and near.fill == first.fill
    assert near.distance == pytest.approx(d) and near.fill_achieved == pytest.approx(first.fill / 1.01, rel=0.01)


# ------------------------------------------------------------------------------------ minimums


def _visible_share(camera, points) -> float:
    uv, z = world_to_pixels(np.array(camera.K), np.array(camera.cam_to_world), points)
    w, h = camera.width, camera.height
    inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    return float(inside.mean())


def test_min_visible_redraws_views_that_cut_the_glass():
    """A tight fill with a wild aim cuts objects off; min_visible redraws those views from the same
    stream, and the kept view shows at least the minimum (recounted here with our own projection)."""
    loose = framed(fill=(0.9, 1.0), **{**PINHOLE, "look_at_jitter": 0.08})
    strict = framed(fill=(0.9, 1.0), **{**PINHOLE, "look_at_jitter": 0.08}, min_visible=0.97, max_redraws=50)
    redrawn = 0
    for (build, _, a), (_, _, b) in zip(cameras(loose, scenes=4), cameras(strict, scenes=4), strict=True):
        assert a.framing.visible == pytest.approx(_visible_share(a, build.glass_points))
        assert b.framing.visible == pytest.approx(_visible_share(b, build.glass_points))
        assert b.framing.met and b.framing.visible >= 0.97
        if b.framing.redraws:
            redrawn += 1
            assert a.framing.visible < 0.97 and b.cam_to_world != a.cam_to_world
        else:
            assert b.model_copy(update={"framing": None}) == a.model_copy(update={"framing": None})
    assert redrawn >= 1, "the jittered tight framing should cut some views"


def _markers_in_view(camera, marker_meta) -> int:
    eye = np.array(camera.cam_to_world)[:3, 3]
    normal = np.array(marker_meta["plate_to_world"])[:3, 2]
    count = 0
    for m in marker_meta["markers"]:
        corners = np.array(m["corners_world"])
        whole = _visible_share(camera, corners) == 1.0
        count += int(whole and np.dot(eye - corners.mean(0), normal) > 0)
    return count


def test_min_markers_redraws_until_enough_markers_are_whole():
    settings = {**PINHOLE, "look_at_jitter": 0.05, "elevation_deg": [20, 80]}
    loose = framed(fill=(0.95, 1.0), scene=MARKER_SCENE, **settings)
    strict = framed(fill=(0.95, 1.0), scene=MARKER_SCENE, min_markers=12, max_redraws=60, **settings)
    redrawn = 0
    for (build, _, a), (_, _, b) in zip(cameras(loose, scenes=3), cameras(strict, scenes=3), strict=True):
        assert a.framing.markers_in_view == _markers_in_view(a, build.markers)
        assert b.framing.markers_in_view == _markers_in_view(b, build.markers)
        assert b.framing.met and b.framing.markers_in_view >= 12
        redrawn += b.framing.redraws > 0
    assert redrawn >= 1


@pytest.mark.filterwarnings("ignore:camera.framing")
def test_a_minimum_never_met_ends_at_the_cap_with_the_best_view():
    """min_visible 1.0 while framing a sphere half the objects' size at full height: the objects spill
    out of every draw, so the loop ends at max_redraws with met false and the best draw kept."""
    recipe = framed(fill=(1.0, 1.0), min_visible=1.0, max_redraws=6, **PINHOLE)
    build = sample_scene(recipe, 0, NamingStore())
    build.sphere = (build.sphere[0], build.sphere[1] / 2)
    with pytest.warns(RuntimeWarning):
        camera = sample_camera(recipe, build, 0)
    f = camera.framing
    assert not f.met and f.redraws == 6 and 0 <= f.kept <= 6
    # the best of the first k + 1 draws, for k = 0..6: never worse with more draws, and the kept one is the best
    best = [sample_camera(framed((1.0, 1.0), min_visible=1.0, max_redraws=k, **PINHOLE), build, 0) for k in range(7)]
    shares = [c.framing.visible for c in best]
    assert shares == sorted(shares) and shares[-1] == f.visible < 1.0 and shares.index(f.visible) == f.kept


def test_no_redraws_allowed_keeps_the_first_draw():
    recipe = framed(fill=(0.9, 0.9), distance=[10.0, 12.0], max_redraws=0)
    with pytest.warns(RuntimeWarning):
        (_, _, camera), *_ = cameras(recipe, scenes=1)
    assert camera.framing.redraws == 0 and camera.framing.kept == 0 and not camera.framing.met


# ------------------------------------------------------------------------------------ records, recipes


def test_framing_is_deterministic_and_serialized():
    recipe = framed(fill=(0.3, 0.8), min_visible=0.9, scene=MARKER_SCENE)
    a = [describe(recipe, sample_scene(recipe, s, NamingStore()), v).model_dump_json() for s in (0, 1) for v in (0, 1)]
    b = [describe(recipe, sample_scene(recipe, s, NamingStore()), v).model_dump_json() for s in (0, 1) for v in (0, 1)]
    assert a == b and len(set(a)) == 4
    camera = json.loads(a[0])["camera"]
    assert set(camera["framing"]) >= {"fill", "fill_achieved", "distance", "clamped", "redraws", "visible", "met"}
    assert Camera.model_validate(camera).model_dump() == camera


def test_recipe_refuses_more_markers_than_the_plate_has():
    with pytest.raises(RecipeError, match="camera.framing.min_markers"):
        tiny_recipe(markers=PLATE, camera={"framing": {"fill": [0.5, 0.7], "min_markers": 13}})  # 12 on the plate
    with pytest.raises(RecipeError, match="camera.framing.min_markers"):
        tiny_recipe(camera={"framing": {"min_markers": 1}})  # no plate
    assert tiny_recipe(markers=PLATE, camera={"framing": {"min_markers": 12}}).camera.framing.min_markers == 12


# ------------------------------------------------------------------------------------ real render


@pytest.mark.render
def test_framed_render_agrees_with_the_ray_cast(tmp_path):
    """A tiny real render of a framed recipe: depth and instance ids still agree with the
    independent ray cast of the stored meshes, K and pose, and the record is in the description."""
    from generator.dataset.reader import read_samples
    from generator.run.pipeline import run

    framing = {"fill": [0.5, 0.8], "min_visible": 0.9}
    recipe = tiny_recipe(samples=2, camera={"distance": [0.3, 3.0], "framing": framing})
    summary = run(recipe, tmp_path)
    assert summary.failed == 0, summary.failures
    for sample in map(decode, read_samples(tmp_path)):
        meta = sample["meta"]
        framing = meta["scene"]["camera"]["framing"]
        assert framing["met"] and framing["visible"] >= 0.9
        depth, ids, _, _ = ray_cast(tmp_path, meta)
        same = (ids > 0) & (ids == sample["mask_obj"])
        assert same.sum() > 0.97 * (ids > 0).sum(), "instance ids disagree with the ray cast"
        rel = np.abs(sample["depth"][same] - depth[same]) / depth[same]
        assert np.median(rel) < 1e-3 and np.percentile(rel, 90) < 1e-2
        glass = np.isin(sample["mask_obj"], [o["id"] for o in meta["objects"] if o["transparent"]])
        assert glass.mean() > 0.02, "framed glass fills more than a sliver of the frame"
