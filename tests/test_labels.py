"""Label maths: sRGB encoding, masks, clean depth, camera-frame normals (pure numpy)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from generator import image_codecs as codecs
from generator.labels import masks as labels
from generator.scene.view.camera import look_at


def srgb_ref(x: float) -> float:
    return 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055


# ------------------------------------------------------------------------------------------- srgb8


@pytest.mark.parametrize(
    "linear, expected",
    [
        (0.0, 0),
        (1.0, 255),
        (0.0031308, round(0.0031308 * 12.92 * 255)),
        (0.5, 188),
        (0.18, 118),
        (0.001, 3),
        (0.214, 127),
        (0.2158605, 128),
    ],
)
def test_srgb8_known_points(linear, expected):
    out = codecs.srgb8(np.array([linear]))
    assert out.dtype == np.uint8
    assert int(out[0]) == expected


def test_srgb8_matches_curve_everywhere():
    x = np.linspace(0, 1, 4097)
    ref = np.round(np.array([srgb_ref(v) for v in x]) * 255)
    assert np.array_equal(codecs.srgb8(x).astype(int), ref.astype(int))
    assert np.all(np.diff(codecs.srgb8(x).astype(int)) >= 0)  # monotone


def test_srgb8_curve_is_continuous_at_the_knee():
    k = 0.0031308
    assert abs(12.92 * k - (1.055 * k ** (1 / 2.4) - 0.055)) < 1e-4
    a, b = codecs.srgb8(np.array([k, np.nextafter(k, 1)]))
    assert abs(int(a) - int(b)) <= 1


def test_srgb8_clips_and_handles_nan():
    out = codecs.srgb8(np.array([-1.0, -1e-9, 1.0000001, 7.5, np.inf, -np.inf, np.nan]))
    assert out.tolist() == [0, 0, 255, 255, 255, 0, 0]


def test_srgb8_keeps_shape():
    img = np.random.default_rng(0).uniform(0, 1, (4, 5, 3)).astype(np.float32)
    out = codecs.srgb8(img)
    assert out.shape == (4, 5, 3) and out.dtype == np.uint8


# ------------------------------------------------------------------------------------------- masks


def test_object_mask():
    raw = np.array([[0.0, 1.0, 2.0000001], [2.9999, np.nan, -3.0], [70000.0, 65535.0, 12.4]], np.float32)
    m = labels.object_mask(raw)
    assert m.dtype == np.uint16
    assert m.tolist() == [[0, 1, 2], [3, 0, 0], [65535, 65535, 12]]


def test_transparent_mask_is_subset_of_object_mask():
    rng = np.random.default_rng(3)
    mask_obj = rng.integers(0, 4, (32, 32)).astype(np.uint16)
    material = rng.integers(0, 3, (32, 32)).astype(np.float32)
    tr = labels.transparent_mask(material, mask_obj)
    assert tr.dtype == np.uint8
    assert set(np.unique(tr)) <= {0, 1}
    assert np.all(tr[mask_obj == 0] == 0)
    expected = (material == labels.TRANSPARENT_PASS_INDEX) & (mask_obj > 0)
    assert np.array_equal(tr.astype(bool), expected)
    assert tr.sum() > 0


def test_transparent_mask_nan_and_rounding():
    mask_obj = np.array([[1, 1, 1, 0]], np.uint16)
    material = np.array([[0.9999, np.nan, 2.0, 1.0]], np.float32)
    assert labels.transparent_mask(material, mask_obj).tolist() == [[1, 0, 0, 0]]


# ------------------------------------------------------------------------------------------- depth


def test_clean_depth():
    depth = np.array([[1.5, np.inf, np.nan, 1e10], [-1.0, 0.0, 2.25, 3.0]], np.float32)
    mask = np.array([[1, 1, 1, 1], [1, 1, 2, 0]], np.uint16)
    out = labels.clean_depth(depth, mask)
    assert out.dtype == np.float32
    assert np.all(np.isfinite(out))
    assert out.tolist() == [[1.5, 0.0, 0.0, 0.0], [0.0, 0.0, 2.25, 0.0]]


def test_clean_depth_zero_outside_mask():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.1, 5, (16, 16)).astype(np.float32)
    depth[rng.uniform(size=depth.shape) < 0.1] = np.inf
    depth[rng.uniform(size=depth.shape) < 0.1] = np.nan
    mask = rng.integers(0, 3, (16, 16)).astype(np.uint16)
    out = labels.clean_depth(depth, mask)
    assert np.all(out[mask == 0] == 0)
    assert np.all(np.isfinite(out)) and np.all(out >= 0)
    ok = (mask > 0) & np.isfinite(depth)
    assert np.array_equal(out[ok], depth[ok])


# ----------------------------------------------------------------------------------------- normals


def test_camera_normals_level_camera():
    # camera at -Y looking along +Y: OpenCV x = +X, y = -Z (down), z = +Y
    c2w = look_at((0, -1, 0), (0, 0, 0))
    world = np.array([[[0, 0, 1], [0, -1, 0], [1, 0, 0], [0, 0, -3]]], float)
    out = labels.camera_normals(world, c2w, np.ones((1, 4), bool))
    expected = [[[0, -1, 0], [0, 0, -1], [1, 0, 0], [0, 1, 0]]]
    assert out.dtype == np.float32
    assert np.allclose(out, expected, atol=1e-6)


def test_camera_normals_tilted_camera():
    # camera above and in front of the table at 45 degrees
    c2w = look_at((0, -1, 1), (0, 0, 0))
    world = np.array([[0, 0, 1.0], [0, -1, 1.0], [1, 0, 0]]).reshape(1, 3, 3)
    out = labels.camera_normals(world, c2w, np.ones((1, 3), bool))
    s = 1 / np.sqrt(2)
    assert np.allclose(out[0], [[0, -s, -s], [0, 0, -1], [1, 0, 0]], atol=1e-6)


def test_camera_normals_unit_and_invalid_zero():
    rng = np.random.default_rng(7)
    world = rng.normal(size=(8, 9, 3)) * rng.uniform(0.1, 10, (8, 9, 1))
    world[0, 0] = np.nan
    world[0, 1] = 0
    valid = rng.uniform(size=(8, 9)) < 0.7
    valid[0, :2] = True
    c2w = look_at((0.3, -0.7, 0.5), (0.02, 0.01, 0.05))
    out = labels.camera_normals(world, c2w, valid)
    assert out.shape == world.shape and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    length = np.linalg.norm(out, axis=-1)
    good = valid.copy()
    good[0, :2] = False
    assert np.allclose(length[good], 1, atol=1e-5)
    assert np.all(out[~good] == 0)
    # a rotation: R @ n_cam recovers the world direction
    back = out[good] @ c2w[:3, :3].T
    w = world[good] / np.linalg.norm(world[good], axis=-1, keepdims=True)
    assert np.allclose(back, w, atol=1e-5)


def test_visible_pixels():
    mask = np.array([[0, 1, 1], [3, 3, 3]], np.uint16)
    assert labels.visible_pixels(mask, [1, 2, 3]) == {1: 2, 2: 0, 3: 3}
    assert labels.visible_pixels(np.zeros((2, 2), np.uint16), [5]) == {5: 0}


def test_make_labels_consistency():
    rng = np.random.default_rng(11)
    h, w = 12, 16
    raw = SimpleNamespace(
        object_index=rng.integers(0, 4, (h, w)).astype(np.float32),
        material_index=rng.integers(0, 2, (h, w)).astype(np.float32),
        depth=np.where(rng.uniform(size=(h, w)) < 0.2, np.inf, rng.uniform(0.3, 2, (h, w))).astype(np.float32),
        normal_world=rng.normal(size=(h, w, 3)).astype(np.float32),
    )
    c2w = look_at((0, -1, 1), (0, 0, 0))
    lab = labels.make_labels(raw, c2w)
    assert set(lab) == {"mask_obj", "mask_tr", "depth", "normal"}
    assert np.all(lab["mask_tr"][lab["mask_obj"] == 0] == 0)
    assert np.all(lab["depth"][lab["mask_obj"] == 0] == 0)
    no_depth = lab["depth"] == 0
    assert np.all(lab["normal"][no_depth] == 0)
    assert np.allclose(np.linalg.norm(lab["normal"][~no_depth], axis=-1), 1, atol=1e-5)
