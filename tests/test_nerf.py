"""NeRF export (`--format nerf`) read the way nerfstudio and instant-ngp read `transforms.json`.

The reader here follows their documented conventions (nerfstudio docs/quickstart/data_conventions.md
and cameras/cameras.py; instant-ngp src/nerf_loader.cu), written independently: OpenGL camera axes
(x right, y up, z back, looking down -z), pixel (i, j)'s centre at (i + 0.5, j + 0.5), z-depth
files scaled by nerfstudio's default depth_unit_scale_factor (1e-3). The multi-view check
unprojects every frame's depth through its camera and projects the points into the scene's other
frames: they must land where those frames' depth agrees, which a flipped axis or a half-pixel shift
would break."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import tiny_recipe

from generator.export import EXPORTERS
from generator.export.nerf import frame_camera, lens_fields
from generator.scene.description import Distortion
from generator.scene.view.camera import intrinsics, project

ROOT = Path(__file__).resolve().parents[1]
MM_PER_M = 1e-3  # "1 mm at 1 m": the relative depth error the consistency check allows (median)
# A point is hidden in the other view where that view's depth is nearer by more than this (relative):
# thin glass walls (a bowl's inner and outer surface, millimetres apart) hide each other.
OCCLUDED = 3e-3


# -- a transforms.json reader in nerfstudio's conventions ----------------------------------------
def load_depth(folder, frame) -> np.ndarray:
    """Metres, as nerfstudio's get_depth_image_from_path with depth_unit_scale_factor 1e-3 (PNG)
    or 1.0 (.npy, float32 metres)."""
    path = folder / frame["depth_file_path"]
    if path.suffix == ".npy":
        return np.load(path).astype(np.float64)
    return cv2.imread(str(path), cv2.IMREAD_ANYDEPTH).astype(np.float64) * 1e-3


def _coeffs(frame):
    return [frame.get(k, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2")]


def distort(frame, fisheye: bool, x, y):
    """nerfstudio's lens model (camera_utils._compute_residual_and_jacobian) on pinhole-normalized
    coordinates (OpenCV orientation, y down): radial 1 + k1 r + k2 r^2 + k3 r^3 + k4 r^4 with
    r = x^2 + y^2, tangential p1, p2; for OPENCV_FISHEYE its input is theta (the ray's angle) along
    the radial direction."""
    k1, k2, k3, k4, p1, p2 = _coeffs(frame)
    if fisheye:
        radius = np.maximum(np.hypot(x, y), 1e-12)
        x, y = x / radius * np.arctan(radius), y / radius * np.arctan(radius)
    r = x * x + y * y
    d = 1 + r * (k1 + r * (k2 + r * (k3 + r * k4)))
    return x * d + 2 * p1 * x * y + p2 * (r + 2 * x * x), y * d + 2 * p2 * x * y + p1 * (r + 2 * y * y)


def undistort(frame, fisheye: bool, xd, yd):
    """The inverse of `distort` (fixed-point iteration, as nerfstudio inverts it when casting rays)."""
    k1, k2, k3, k4, p1, p2 = _coeffs(frame)
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r = x * x + y * y
        d = 1 + r * (k1 + r * (k2 + r * (k3 + r * k4)))
        x, y = (xd - 2 * p1 * x * y - p2 * (r + 2 * x * x)) / d, (yd - 2 * p2 * x * y - p1 * (r + 2 * y * y)) / d
    if fisheye:
        theta = np.maximum(np.hypot(x, y), 1e-12)
        x, y = x / theta * np.tan(theta), y / theta * np.tan(theta)
    return x, y


def unproject(transforms, frame, depth) -> tuple[np.ndarray, np.ndarray]:
    """World points of every pixel with depth (and the validity mask): the ray through the pixel
    centre (+0.5), undistorted, as the OpenGL camera direction (x, -y, -1) scaled by the z-depth
    and moved by transform_matrix."""
    h, w = depth.shape
    jj, ii = np.mgrid[0:h, 0:w]
    fisheye = transforms["camera_model"] == "OPENCV_FISHEYE"
    xd, yd = (ii + 0.5 - frame["cx"]) / frame["fl_x"], (jj + 0.5 - frame["cy"]) / frame["fl_y"]
    x, y = undistort(frame, fisheye, xd, yd)
    dirs = np.stack([x, -y, -np.ones_like(x)], -1)
    c2w = np.array(frame["transform_matrix"])
    points = c2w[:3, 3] + (depth[..., None] * dirs) @ c2w[:3, :3].T
    return points.reshape(-1, 3), depth.ravel() > 0


def to_pixels(transforms, frame, points) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel positions (centre of pixel (0, 0) at (0, 0)) and z-depths of world points."""
    c2w = np.array(frame["transform_matrix"])
    cam = (points - c2w[:3, 3]) @ c2w[:3, :3]  # OpenGL camera frame: in front means z < 0
    z = -cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xd, yd = distort(frame, transforms["camera_model"] == "OPENCV_FISHEYE", cam[:, 0] / z, -cam[:, 1] / z)
    u, v = frame["fl_x"] * xd + frame["cx"] - 0.5, frame["fl_y"] * yd + frame["cy"] - 0.5
    return np.stack([u, v], -1), z


def sample_depth(depth, uv) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear z-depth at uv (interpolating 1/z: exact on planes), valid where the four neighbours
    have depth and lie on one surface (within 2 %)."""
    h, w = depth.shape
    u0, v0 = np.floor(uv[:, 0]), np.floor(uv[:, 1])
    ok = np.isfinite(uv).all(1) & (u0 >= 0) & (v0 >= 0) & (u0 < w - 1) & (v0 < h - 1)
    u0i, v0i = np.where(ok, u0, 0).astype(int), np.where(ok, v0, 0).astype(int)
    corners = np.stack([depth[v0i + dv, u0i + du] for dv, du in ((0, 0), (0, 1), (1, 0), (1, 1))], -1)
    ok &= (corners > 0).all(1)
    lo, hi = corners.min(1), corners.max(1)
    ok &= hi < lo * 1.02
    fu, fv = uv[:, 0] - u0, uv[:, 1] - v0
    weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], -1)
    with np.errstate(divide="ignore"):
        inverse = (weights / np.where(corners > 0, corners, 1.0)).sum(1)
    return np.where(ok, 1.0 / inverse, 0.0), ok


def consistency(folder, transforms: dict) -> list[tuple[int, int, float, int]]:
    """Per ordered frame pair (a, b): the median relative depth disagreement of a's points seen in b
    (points b sees something nearer than, by more than OCCLUDED, left out) and the point count."""
    frames = transforms["frames"]
    depths = [load_depth(folder, f) for f in frames]
    results = []
    for a, fa in enumerate(frames):
        points, valid = unproject(transforms, fa, depths[a])
        for b, fb in enumerate(frames):
            if a == b:
                continue
            uv, z = to_pixels(transforms, fb, points[valid])
            seen, ok = sample_depth(depths[b], uv)
            ok &= z > 0
            relative = (seen[ok] - z[ok]) / z[ok]
            relative = relative[relative > -OCCLUDED]
            median = float(np.median(np.abs(relative))) if len(relative) else np.inf
            results.append((a, b, median, len(relative)))
    return results


def _two_view_scenes(out):
    scenes = []
    for path in sorted(out.glob("scene_*/transforms.json")):
        transforms = json.loads(path.read_text())
        if len(transforms["frames"]) >= 2:
            scenes.append((path.parent, transforms))
    return scenes


# -- the export against that reader ---------------------------------------------------------------
# One scene seen from two cameras, far enough back that the table shows around the objects.
MULTI_VIEW = {"samples": 2, "views_per_scene": 2, "camera": {"distance": [0.7, 0.9]}}


@pytest.fixture(scope="module")
def synthetic_multi_view(tmp_path_factory):
    """One scene seen from two cameras, z-buffer pixels at 96x72 (tests/synthetic.py)."""
    from synthetic import write_dataset

    return write_dataset(tiny_recipe(**MULTI_VIEW), tmp_path_factory.mktemp("nerf_synthetic"))


MARKER_PLATE_LENS = {"model": "opencv", "coeffs": [-0.12, 0.03, 0.0005, -0.0005, 0.0]}  # recipes/marker_plate.yaml


@pytest.fixture(
    scope="module",
    params=[
        "synthetic",
        pytest.param("rendered", marks=pytest.mark.render),
        pytest.param("rendered-lens", marks=pytest.mark.render),
    ],
)
def multi_view(request, tmp_path_factory):
    """`synthetic_multi_view`, and (render tier) the same recipe rendered by Cycles at 64x48, with a
    pinhole and with marker_plate.yaml's OpenCV lens."""
    if request.param == "synthetic":
        return request.getfixturevalue("synthetic_multi_view")
    from generator.run.pipeline import run

    out = tmp_path_factory.mktemp(f"nerf_{request.param}")
    lens = MARKER_PLATE_LENS if request.param == "rendered-lens" else {"model": "none", "coeffs": []}
    camera = {**MULTI_VIEW["camera"], "distortion": lens}
    recipe = tiny_recipe(**{**MULTI_VIEW, "camera": camera}, render={"width": 64, "height": 48, "samples": 2})
    assert run(recipe, out).failed == 0
    return out


@pytest.mark.parametrize("depth", ["png", "npy"])
def test_views_agree_through_the_exported_cameras(multi_view, tmp_path, depth):
    """Cameras agree across views: a frame's depth unprojected through its transforms.json camera lands where
    the other frame's depth agrees, median < 1 mm at 1 m (uint16 mm PNG or float32 .npy)."""
    summary = EXPORTERS["nerf"](multi_view, tmp_path / "nerf", depth=depth)
    scenes = _two_view_scenes(tmp_path / "nerf")
    assert len(scenes) == summary["scenes"] == 1 and not summary["warnings"]
    for folder, transforms in scenes:
        for a, b, median, count in consistency(folder, transforms):
            assert count > 100, (folder.name, a, b, count)  # the views overlap
            assert median < MM_PER_M, f"{folder.name} frame {a} -> {b}: median {median * 1e3:.3f} mm at 1 m"


def _half_pixel_and_flip(transforms: dict) -> tuple[dict, dict]:
    """The export with OpenCV's pixel centres (cx, cy unshifted) and with OpenCV's camera axes."""
    shifted = json.loads(json.dumps(transforms))
    flipped = json.loads(json.dumps(transforms))
    for fs, ff in zip(shifted["frames"], flipped["frames"], strict=True):
        fs["cx"], fs["cy"] = fs["cx"] - 0.5, fs["cy"] - 0.5
        ff["transform_matrix"] = (np.array(ff["transform_matrix"]) @ np.diag([1.0, -1, -1, 1])).tolist()
    return shifted, flipped


def test_the_check_catches_a_half_pixel_shift_and_a_flipped_axis(synthetic_multi_view, tmp_path):
    EXPORTERS["nerf"](synthetic_multi_view, tmp_path / "nerf", depth="npy")
    [(folder, transforms)] = _two_view_scenes(tmp_path / "nerf")
    exact = max(median for *_, median, _ in consistency(folder, transforms))
    shifted, flipped = _half_pixel_and_flip(transforms)
    half_pixel = max(median for *_, median, _ in consistency(folder, shifted))
    assert exact < 1e-5 and half_pixel > MM_PER_M, (exact, half_pixel)
    assert all(count < 100 or median > 10 * MM_PER_M for *_, median, count in consistency(folder, flipped))


def test_layout_keys_and_files(synthetic, tmp_path):
    """What both readers open: keys, relative paths that exist, image sizes, depth units, masks."""
    _, root, samples = synthetic
    out = tmp_path / "nerf"
    summary = EXPORTERS["nerf"](root, out, mask="objects")
    assert summary["scenes"] == 2 and summary["samples"] == len(samples) and summary["opaque"]
    by_key = {s["__key__"]: s for s in samples}
    for twin, folder in (("transparent", out / "scene_000000"), ("opaque", out / "opaque" / "scene_000000")):
        transforms = json.loads((folder / "transforms.json").read_text())
        assert transforms["opacify"]["images"] == twin and sorted(p.name for p in folder.glob("*.json")) == [
            "transforms.json"  # instant-ngp loads every .json in the folder it is given
        ]
        assert transforms["camera_model"] == "OPENCV" and transforms["integer_depth_scale"] == 1e-3
        for frame in transforms["frames"]:
            s = by_key[frame["opacify_key"]]
            K, c2w = np.array(s["meta"]["K"]), np.array(s["meta"]["cam_to_world"])
            assert (frame["fl_x"], frame["cx"], frame["cy"]) == (K[0, 0], K[0, 2] + 0.5, K[1, 2] + 0.5)
            assert (frame["w"], frame["h"]) == (s["meta"]["width"], s["meta"]["height"])
            np.testing.assert_allclose(np.array(frame["transform_matrix"])[:3, 2], -c2w[:3, 2])  # +z backwards
            image = cv2.imread(str(folder / frame["file_path"]), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(image[..., ::-1], s[twin])
            depth = cv2.imread(str(folder / frame["depth_file_path"]), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and frame["depth_path"] == frame["depth_file_path"]
            np.testing.assert_allclose(depth * 1e-3, s["depth"], atol=0.5e-3 + 1e-6)
            mask = cv2.imread(str(folder / frame["mask_path"]), cv2.IMREAD_UNCHANGED)
            assert mask.ndim == 2 and set(np.unique(mask)) <= {0, 255}
            np.testing.assert_array_equal(mask > 0, s["mask_obj"] > 0)


def test_single_view_scenes_are_exported_with_a_warning(synthetic, tmp_path):
    _, root, _ = synthetic  # 3 samples, 2 views per scene: scene 1 has one view
    summary = EXPORTERS["nerf"](root, tmp_path / "nerf", opaque=False)
    assert (tmp_path / "nerf" / "scene_000001" / "transforms.json").is_file()
    assert not (tmp_path / "nerf" / "opaque").exists()
    assert any("1 of 2 scenes have a single view (scene_000001)" in w for w in summary["warnings"])


def test_cli_export_and_refusals(synthetic, tmp_path):
    from generator.cli import main

    _, root, _ = synthetic
    out = tmp_path / "nerf"
    assert main(["export", str(root), "--format", "nerf", str(out)]) == 0
    assert (out / "scene_000000" / "transforms.json").is_file()
    with pytest.raises(FileExistsError, match="not empty"):
        EXPORTERS["nerf"](root, out)
    with pytest.raises(ValueError, match="depth 'exr': allowed png, npy"):
        EXPORTERS["nerf"](root, tmp_path / "other", depth="exr")


# -- lenses: the exported keys under nerfstudio's distortion model --------------------------------
@pytest.mark.parametrize(
    "distortion",
    [
        {"model": "opencv", "coeffs": [-0.12, 0.03, 0.0005, -0.0005, 0.0]},  # recipes/marker_plate.yaml
        {"model": "opencv", "coeffs": [-0.2, 0.05, 0.001, 0.002, -0.01]},
        {"model": "fisheye", "coeffs": [0.02, -0.01, 0.0, 0.0]},  # recipes/underwater_markers.yaml's lens
        {"model": "fisheye", "coeffs": [0.05, -0.02, 0.004, -0.001]},
    ],
)
def test_lens_keys_reproduce_opencv_projection(distortion):
    K = intrinsics(640, 480, 24.0, 36.0)
    meta = {"K": K.tolist(), "width": 640, "height": 480, "distortion": distortion}
    fields, _ = frame_camera(meta)
    fisheye = fields["camera_model"] == "OPENCV_FISHEYE"
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-0.5, 0.5, (500, 2)), rng.uniform(0.8, 2.0, 500)])
    xd, yd = distort(fields, fisheye, points[:, 0] / points[:, 2], points[:, 1] / points[:, 2])
    pixels = np.stack([fields["fl_x"] * xd + fields["cx"], fields["fl_y"] * yd + fields["cy"]], -1) - 0.5
    np.testing.assert_allclose(pixels, project(points, K, Distortion(**distortion)), atol=1e-6)
    x, y = undistort(fields, fisheye, xd, yd)
    np.testing.assert_allclose(np.stack([x, y], -1), points[:, :2] / points[:, 2:], atol=1e-9)
    if distortion["model"] == "fisheye":
        assert fields["is_fisheye"] and fields["camera_model"] == "OPENCV_FISHEYE"


def test_lenses_the_formats_lack():
    with pytest.raises(ValueError, match=r"k4..k6 = \[0.001, 0.0, 0.0\]: .* no rational model"):
        lens_fields({"model": "opencv", "coeffs": [0.1, 0.0, 0.0, 0.0, 0.0, 0.001, 0.0, 0.0]})
    _, warnings = lens_fields({"model": "opencv", "coeffs": [0.1, 0.0, 0.0, 0.0, 0.02]})
    assert warnings and "instant-ngp reads k1 k2 p1 p2 only" in warnings[0]


def test_flat_port_exports_the_water_calibration():
    """recipes/underwater_markers.yaml (fisheye behind a flat port): the frames carry meta.json's
    water_calibration, which puts water points within its stated max_px of the exact port mapping."""
    from generator.recipe import load_recipe
    from generator.scene.assets import NamingStore
    from generator.scene.sampling import describe, sample_scene
    from generator.scene.view.lens import camera_meta

    recipe = load_recipe(ROOT / "recipes" / "underwater_markers.yaml")
    camera = describe(recipe, sample_scene(recipe, 0, NamingStore()), view_index=0).camera
    meta = {"K": camera.K, "width": camera.width, "height": camera.height, **camera_meta(camera)}
    fields, warnings = frame_camera(meta)
    assert fields["camera_model"] == "OPENCV_FISHEYE"
    assert any("no refraction model" in w and "rms 0." in w for w in warnings)
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.6, 0.6, (400, 2)), rng.uniform(1.0, 3.0, 400)])
    exact = project(points, camera.K, camera.distortion, camera.housing)
    xd, yd = distort(fields, True, points[:, 0] / points[:, 2], points[:, 1] / points[:, 2])
    pixels = np.stack([fields["fl_x"] * xd + fields["cx"], fields["fl_y"] * yd + fields["cy"]], -1) - 0.5
    inside = (exact >= 0).all(1) & (exact < [camera.width, camera.height]).all(1)
    error = np.linalg.norm(pixels - exact, axis=1)[inside]
    assert inside.sum() > 100 and error.max() <= meta["water_calibration"]["max_px"] + 0.05, error.max()
