"""Lens models: OpenCV / fisheye distortion by rendering a wider pinhole and warping (generator.scene.view.lens)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import decode, render_fixture, tiny_recipe
from raycast import intersect

from generator.dataset.reader import read_samples
from generator.recipe import RecipeError
from generator.scene.description import Camera, Distortion
from generator.scene.objects.meshes import load_ply
from generator.scene.view import lens
from generator.scene.view.camera import is_distorted, project

OPENCV = {"model": "opencv", "coeffs": [-0.32, 0.12, 0.002, -0.0015, -0.02]}
FISHEYE = {"model": "fisheye", "coeffs": [0.08, -0.03, 0.01, -0.002]}


def _camera(distortion, w=96, h=72, f=90.0):
    K = [[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]]
    return Camera(
        width=w,
        height=h,
        focal_mm=35,
        sensor_width_mm=35.0 * w / f,
        K=K,
        cam_to_world=np.eye(4).tolist(),
        distortion=Distortion(**distortion),
    )


def _newton_rays(K, distortion, w, h, iterations=30):
    """Normalized pinhole coordinates of each pixel by inverting OpenCV's forward projection
    (Newton, numerical Jacobian): independent of the cv2.undistortPoints the renderer uses."""
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    target = np.column_stack([u.ravel(), v.ravel()])
    K = np.asarray(K)
    xy = (target - K[:2, 2]) / np.diag(K)[:2]
    fwd = lambda p: project(np.column_stack([p, np.ones(len(p))]), K, distortion)  # noqa: E731
    eps = 1e-6
    for _ in range(iterations):
        r = fwd(xy) - target
        jx = (fwd(xy + [eps, 0]) - fwd(xy)) / eps
        jy = (fwd(xy + [0, eps]) - fwd(xy)) / eps
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        dx = (jy[:, 1] * r[:, 0] - jy[:, 0] * r[:, 1]) / det
        dy = (-jx[:, 1] * r[:, 0] + jx[:, 0] * r[:, 1]) / det
        xy = xy - np.column_stack([dx, dy])
    assert np.abs(fwd(xy) - target).max() < 1e-4
    return xy


def test_recipe_validates_coefficient_counts():
    tiny_recipe(camera={"distortion": OPENCV})
    tiny_recipe(camera={"distortion": FISHEYE})
    with pytest.raises(RecipeError, match="coefficients"):
        tiny_recipe(camera={"distortion": {"model": "fisheye", "coeffs": [0.1, 0.2]}})
    with pytest.raises(RecipeError):
        tiny_recipe(camera={"distortion": {"model": "brown"}})


def test_default_camera_is_undistorted_and_not_serialized():
    from generator.scene.assets import NamingStore
    from generator.scene.sampling import describe, sample_scene

    recipe = tiny_recipe()
    desc = describe(recipe, sample_scene(recipe, 0, NamingStore()), 0)
    assert not is_distorted(desc.camera.distortion)
    assert "distortion" not in desc.model_dump(mode="json")["camera"]  # old descriptions: byte-identical


@pytest.mark.parametrize("distortion", [OPENCV, FISHEYE], ids=["opencv", "fisheye"])
def test_render_camera_covers_every_ray(distortion):
    cam = _camera(distortion)
    rc = lens.render_camera(cam)
    assert rc.width > cam.width and rc.height > cam.height  # barrel distortion: a wider field of view
    xy = _newton_rays(cam.K, cam.distortion, cam.width, cam.height)
    expect = xy @ rc.K[:2, :2].T + rc.K[:2, 2]
    got = np.column_stack([rc.map_x.ravel(), rc.map_y.ravel()])
    assert np.abs(got - expect).max() < 1e-3
    assert got.min() >= 0 and got[:, 0].max() <= rc.width - 1 and got[:, 1].max() <= rc.height - 1


def test_warp_moves_a_point_where_opencv_projects_it():
    """A dot drawn in the undistorted render at K_render x lands at cv2.projectPoints(x)."""
    cam = _camera(OPENCV, 200, 150, 150.0)
    rc = lens.render_camera(cam)
    rng = np.random.default_rng(1)
    for _ in range(10):
        p = np.array([*rng.uniform(-0.5, 0.5, 2), 1.0])
        u, v = project(p[None], cam.K, cam.distortion)[0]
        if not (3 < u < 196 and 3 < v < 146):
            continue
        img = np.zeros((rc.height, rc.width), np.float32)
        ur, vr = (rc.K @ p)[:2]
        yy, xx = np.mgrid[: rc.height, : rc.width]
        img[:] = np.exp(-((xx - ur) ** 2 + (yy - vr) ** 2) / (2 * 1.5**2))
        out = lens.warp(img, rc, nearest=False)
        yy, xx = np.mgrid[: cam.height, : cam.width]
        win = (np.abs(xx - u) < 6) & (np.abs(yy - v) < 6)
        w = out * win
        centroid = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
        assert np.linalg.norm(centroid - [u, v]) < 0.3


# -- real renders ----------------------------------------------------------------------------
@render_fixture(scope="module", params=[OPENCV, FISHEYE], ids=["opencv", "fisheye"])
def distorted(request, tmp_path_factory):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        samples=1,
        views_per_scene=1,
        camera={"distortion": request.param, "focal_mm": [24, 24]},
        outputs=["transparent", "mask_obj", "mask_tr", "depth", "normal"],
    )
    out = tmp_path_factory.mktemp("lens")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return out, [decode(s) for s in read_samples(out)]


def _cast_rays(root: Path, meta: dict, xy: np.ndarray):
    """Independent ray cast along the distorted pixels' rays: z-depth and object id per pixel."""
    c2w = np.array(meta["cam_to_world"])
    dirs = np.column_stack([xy, np.ones(len(xy))]) @ c2w[:3, :3].T  # camera z = 1: t is z-depth
    depth, ids = np.full(len(xy), np.inf), np.zeros(len(xy), int)
    for obj in meta["objects"]:
        verts, faces, _ = load_ply(Path(root) / obj["mesh"])
        m = np.array(obj["object_to_world"])
        tri = (verts.astype(np.float64) @ m[:3, :3].T + m[:3, 3])[faces]
        t, _ = intersect(c2w[:3, 3], dirs, tri)
        closer = t < depth
        depth[closer], ids[closer] = t[closer], obj["id"]
    depth[~np.isfinite(depth)] = 0
    return depth, ids


def test_distorted_render_matches_ray_cast_through_the_lens(distorted):
    root, samples = distorted
    s = samples[0]
    meta = s["meta"]
    dist = Distortion(**meta["distortion"])
    assert meta["distortion"]["model"] in ("opencv", "fisheye") and is_distorted(dist)
    assert meta["scene"]["camera"]["distortion"] == meta["distortion"]
    h, w = meta["height"], meta["width"]
    assert s["transparent"].shape == (h, w, 3)
    xy = _newton_rays(meta["K"], dist, w, h)
    depth, ids = _cast_rays(root, meta, xy)
    depth, ids = depth.reshape(h, w), ids.reshape(h, w)
    same = (ids > 0) & (ids == s["mask_obj"])
    assert same.sum() > 0.97 * (ids > 0).sum(), f"ids agree on {same.sum()} of {(ids > 0).sum()}"
    rel = np.abs(s["depth"][same] - depth[same]) / depth[same]
    assert np.median(rel) < 1e-3 and np.percentile(rel, 90) < 1e-2
    # the pinhole model would put the objects elsewhere: the check has teeth
    K = np.array(meta["K"])
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    pin = np.column_stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]])
    _, pin_ids = _cast_rays(root, meta, pin)
    nontable = [o["id"] for o in meta["objects"] if o["category"] != "table"]
    obj = np.isin(s["mask_obj"], nontable)
    agree_pin = np.mean(pin_ids.reshape(h, w)[obj] == s["mask_obj"][obj])
    agree_lens = np.mean(ids[obj] == s["mask_obj"][obj])
    assert agree_lens > 0.97 and agree_pin < agree_lens - 0.05, (agree_lens, agree_pin)
    # normals stay unit vectors, depth zero exactly off surfaces
    n = np.linalg.norm(s["normal"], axis=-1)
    np.testing.assert_allclose(n[s["depth"] > 0], 1.0, atol=1e-4)
    np.testing.assert_array_equal(s["depth"] > 0, s["mask_obj"] > 0)


def test_distorted_vertices_project_onto_their_object(distorted):
    """Mesh vertices projected with cv2.projectPoints / cv2.fisheye.projectPoints land on pixels of
    their object at their depth (where they are the visible surface)."""
    root, samples = distorted
    meta = samples[0]["meta"]
    s = samples[0]
    dist = Distortion(**meta["distortion"])
    w2c = np.linalg.inv(np.array(meta["cam_to_world"]))
    hits = total = 0
    for obj in meta["objects"]:
        if obj["category"] == "table":
            continue
        verts, _, _ = load_ply(root / obj["mesh"])
        m = np.array(obj["object_to_world"])
        pc = (verts @ m[:3, :3].T + m[:3, 3]) @ w2c[:3, :3].T + w2c[:3, 3]
        uv = project(pc, meta["K"], dist)
        ui, vi = np.rint(uv).astype(int).T
        inside = (ui >= 1) & (vi >= 1) & (ui < meta["width"] - 1) & (vi < meta["height"] - 1)
        ui, vi, z = ui[inside], vi[inside], pc[inside, 2]
        visible = np.abs(s["depth"][vi, ui] - z) < 0.002  # the vertex is the surface seen there
        total += int(visible.sum())
        hits += int(np.sum(s["mask_obj"][vi, ui][visible] == obj["id"]))
    assert total > 20 and hits >= 0.97 * total, (hits, total)
