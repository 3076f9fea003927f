"""The ArUco pose plate: texture, recorded corners, and detection in real renders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import PLATE, decode, render_fixture, tiny_recipe
from test_labels import srgb_ref

from generator.dataset.reader import read_samples
from generator.recipe import Markers, RecipeError
from generator.scene.assets import NamingStore
from generator.scene.description import Distortion
from generator.scene.sampling import describe, sample_scene
from generator.scene.set import markers
from generator.scene.view.camera import project


def test_plate_texture_decodes_to_its_ids_and_corners():
    """The texture itself, detected by cv2.aruco, gives the recorded ids at the recorded corners."""
    m = Markers(**PLATE)
    plate = markers.make_plate(m)
    image = cv2.imdecode(np.frombuffer(plate.png, np.uint8), cv2.IMREAD_GRAYSCALE)
    image = cv2.copyMakeBorder(image, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    detector = cv2.aruco.ArucoDetector(markers.aruco_dictionary(m.dictionary))
    corners, ids, _ = detector.detectMarkers(image)
    assert sorted(ids.ravel().tolist()) == list(range(12))  # 4x4 border ring
    ppm = (image.shape[1] - 40) / plate.size[0]
    for c, i in zip(corners, ids.ravel(), strict=True):
        rec = np.array(next(k for k in plate.markers if k["id"] == i)["corners_plate"])
        px = np.column_stack([(rec[:, 0] + plate.size[0] / 2) * ppm + 20, (plate.size[1] / 2 - rec[:, 1]) * ppm + 20])
        # detector corners sit on the outer black border's pixel edges (within a pixel)
        assert np.abs(c.reshape(4, 2) - px).max() < 1.5
    # print albedos, not 0 / 255: an albedo-1 white clips in the renders and erodes the black borders
    paper, ink = (round(255 * srgb_ref(a)) for a in (markers.PAPER_ALBEDO, markers.INK_ALBEDO))
    assert set(np.unique(image[20:-20, 20:-20]).tolist()) == {ink, paper}


def test_recipe_checks_ids():
    with pytest.raises(RecipeError):
        tiny_recipe(markers={**PLATE, "ids": [1, 1]})
    with pytest.raises(RecipeError):
        tiny_recipe(markers={**PLATE, "count": 13})


def test_objects_stand_on_the_plate_and_defaults_are_unchanged():
    base = tiny_recipe()
    plain = describe(base, sample_scene(base, 0, NamingStore()), 0)
    assert plain.markers is None and "markers" not in plain.model_dump()
    assert all(o.category != "marker_plate" for o in plain.objects)
    recipe = tiny_recipe(markers=PLATE, transparent={"count": [1, 1], "height": [0.05, 0.06]})
    desc = describe(recipe, sample_scene(recipe, 0, NamingStore()), 0)
    plate = next(o for o in desc.objects if o.category == "marker_plate")
    assert desc.markers["plate_object_id"] == plate.id
    top = desc.markers["thickness_m"]
    for o in desc.objects:
        if o.category not in ("table", "marker_plate"):
            assert top - 1e-9 <= np.array(o.object_to_world)[2, 3] < top + 0.005  # on the plate top
    for k in desc.markers["markers"]:
        c = np.array(k["corners_world"])
        assert np.allclose(c[:, 2], top)
        e = np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)
        np.testing.assert_allclose(e, PLATE["size_m"], rtol=1e-6)
        # detector order seen from above (z up): top-left, top-right, bottom-right, bottom-left = clockwise
        n = np.cross(c[1] - c[0], c[3] - c[0])
        assert n[2] < 0


def _render(tmp_path_factory, name, **camera):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        samples=2,
        views_per_scene=2,
        markers=PLATE,
        render={"width": 320, "height": 240, "samples": 16},
        camera={
            "distance": [0.45, 0.5],
            "elevation_deg": [62, 75],
            "focal_mm": [30, 30],
            "look_at_jitter": 0.0,
            **camera,
        },
        transparent={"count": [1, 1], "height": [0.05, 0.07], "decorations": {}},
        distractors={"count": [0, 0]},
        environment={"strength": [1.0, 1.2]},
        outputs=["transparent", "mask_obj", "depth"],
    )
    out = tmp_path_factory.mktemp(name)
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    assert list(out.glob("textures/*.png"))
    return [decode(s) for s in read_samples(out)]


@render_fixture(scope="module")
def plate_renders(tmp_path_factory):
    return _render(tmp_path_factory, "plate")


@render_fixture(scope="module")
def distorted_plate_renders(tmp_path_factory):
    return _render(
        tmp_path_factory, "plate_lens", distortion={"model": "opencv", "coeffs": [-0.25, 0.08, 0.001, -0.001, 0.0]}
    )


def _detect(sample):
    meta = sample["meta"]
    detected = markers.detect(sample["transparent"], meta["markers"]["dictionary"])
    corners, ids = [c for _, c in detected], [i for i, _ in detected]
    recorded = {k["id"]: np.array(k["corners_world"]) for k in meta["markers"]["markers"]}
    w2c = np.linalg.inv(np.array(meta["cam_to_world"]))
    dist = Distortion(**meta["distortion"])
    errors, found = [], []
    for c, i in zip(corners, np.ravel(ids) if ids is not None else [], strict=True):
        assert int(i) in recorded, f"detected id {i} not on the plate"
        pc = recorded[int(i)] @ w2c[:3, :3].T + w2c[:3, 3]
        expect = project(pc, meta["K"], dist)
        errors.append(np.linalg.norm(c.reshape(4, 2) - expect, axis=1))
        found.append(int(i))
    return found, np.array(errors), recorded, corners, ids


def signed(sample):
    """Detected minus projected corner positions (N*4, 2)."""
    meta = sample["meta"]
    found, _, recorded, corners, ids = _detect(sample)
    w2c = np.linalg.inv(np.array(meta["cam_to_world"]))
    out = []
    for c, i in zip(corners, np.ravel(ids), strict=True):
        pc = recorded[int(i)] @ w2c[:3, :3].T + w2c[:3, 3]
        out.append(c.reshape(4, 2) - project(pc, meta["K"], Distortion(**meta["distortion"])))
    return np.concatenate(out)


def _check(samples, label, median=0.7, worst=2.0):
    all_err, shifts = [], []
    for s in samples:
        found, err, recorded, _, _ = _detect(s)
        assert len(found) >= 6, f"{label}: only {len(found)} markers detected"
        assert len(set(found)) == len(found)
        all_err.append(err.ravel())
        shifts.append(signed(s))
    err = np.concatenate(all_err)
    print(f"{label}: {len(err) // 4} markers, corner error median {np.median(err):.3f} px, max {err.max():.3f} px")
    # cv2.aruco's corners lie ~0.5 px inside the true corners of an anti-aliased sRGB marker (1.0-1.3 px
    # where the plate's white clips), the same inward bias for every marker: no shift
    assert np.median(err) < median and err.max() < worst, (np.median(err), err.max())
    shift = np.concatenate(shifts).mean(0)
    assert np.all(np.abs(shift) < 0.25), shift


def test_detected_markers_match_recorded_corners(plate_renders):
    _check(plate_renders, "pinhole")
    assert plate_renders[0]["meta"]["distortion"] == {"model": "none", "coeffs": []}


def test_detected_markers_match_in_a_distorted_image(distorted_plate_renders):
    """cv2.projectPoints with the recorded K + distortion puts the corners where the detector finds them."""
    _check(distorted_plate_renders, "opencv distortion", 0.8, 2.2)  # + the warp's bilinear blur


RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "marker_plate.yaml"


@render_fixture(scope="module")
def marker_plate_views(tmp_path_factory):
    """Two 640x480 views of recipes/marker_plate.yaml's plate and lens (the size the pose targets are
    stated for), at the near end of its camera range and 16 spp to stay quick."""
    from generator.run.pipeline import run

    data = yaml.safe_load(RECIPE.read_text())
    recipe = tiny_recipe(
        seed=3,
        samples=2,
        views_per_scene=2,
        markers=data["markers"],
        render={"width": 640, "height": 480, "samples": 16},
        camera={**data["camera"], "distance": [0.6, 0.75], "focal_mm": [30, 35], "elevation_deg": [45, 80]},
        transparent={"count": [1, 1], "height": [0.06, 0.08], "decorations": {}},
        distractors={"count": [0, 0]},
        outputs=["transparent"],
    )
    out = tmp_path_factory.mktemp("marker_plate")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return [decode(s) for s in read_samples(out)]


def test_detected_corners_are_the_stored_corners_at_640x480(marker_plate_views):
    """The detector's sub-pixel corners against `corners_world` projected with the stored
    pose, K and distortion: median < 0.6 px on every view with >= 4 markers, PnP within 0.5 deg / 0.5 %."""
    for s in marker_plate_views:
        meta = s["meta"]
        pairs = markers.corner_offsets(s["transparent"], meta)
        assert len(pairs) >= 4, f"{s['__key__']}: {len(pairs)} markers"
        found, expected = np.concatenate([p[1] for p in pairs]), np.concatenate([p[2] for p in pairs])
        distance = np.linalg.norm(found - expected, axis=1)
        pose, _ = markers.camera_pose_from_image(s["transparent"], meta)
        plate = np.array(meta["markers"]["plate_to_world"])[:3, 3]
        deg, rel = markers.pose_error(pose, np.array(meta["cam_to_world"]), plate)
        print(
            f"{s['__key__']}: {len(pairs)} markers, corner distance median {np.median(distance):.3f} px, "
            f"max {distance.max():.3f} px; PnP {deg:.3f} deg, {100 * rel:.3f} %"
        )
        assert np.median(distance) < 0.6, np.median(distance)
        assert np.all(np.abs((found - expected).mean(0)) < 0.25)  # no shift: the UVs put texels where meta says
        assert deg < 0.5 and rel < 0.005, (deg, rel)


def test_pnp_recovers_the_camera_pose(distorted_plate_renders):
    """The pose tracking of Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations":
    PnP (RANSAC) on every detected corner -> the stored camera pose."""
    for s in distorted_plate_renders:
        meta = s["meta"]
        found, _, recorded, corners, ids = _detect(s)
        obj = np.concatenate([recorded[i] for i in found])
        img = np.concatenate([c.reshape(4, 2) for c in corners])
        dist = np.array(meta["distortion"]["coeffs"])
        ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, img, np.array(meta["K"]), dist, reprojectionError=2.0)
        assert ok
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.array(meta["K"]), dist, rvec, tvec)
        w2c = np.linalg.inv(np.array(meta["cam_to_world"]))
        R = cv2.Rodrigues(rvec)[0]
        angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ w2c[:3, :3]) - 1) / 2, -1, 1)))
        eye = -R.T @ tvec.ravel()
        true_eye = np.array(meta["cam_to_world"])[:3, 3]
        rel = np.linalg.norm(eye - true_eye) / np.linalg.norm(
            true_eye - np.array(meta["markers"]["plate_to_world"])[:3, 3]
        )
        print(f"PnP: rotation error {angle:.3f} deg, translation error {100 * rel:.3f} % of distance")
        # 320x240 with ~1 px detector bias; the < 0.5 % target is for 640x480
        assert angle < 0.5 and rel < 0.015
