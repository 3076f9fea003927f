"""Camera maths: Blender-derived intrinsics, look_at frames, pinhole projection and rays, Blender conversion.
(Lens distortion and the flat port through the same `project` / `pixel_rays`: test_lens, test_underwater.)"""

from __future__ import annotations

import numpy as np
import pytest

from generator.scene.description import Camera
from generator.scene.view.camera import (
    OPENCV_TO_BLENDER,
    from_blender_camera,
    intrinsics,
    look_at,
    pixel_rays,
    project,
    sensor_fit_axis,
    to_blender_camera,
)

# ------------------------------------------------------------------------------------- intrinsics


def test_auto_fit_landscape():
    K = intrinsics(640, 480, 35.0, 36.0)
    assert K[0, 0] == pytest.approx(35 / 36 * 640)
    assert K[1, 1] == K[0, 0]  # square pixels
    assert (K[0, 2], K[1, 2]) == (319.5, 239.5)  # OpenCV pixel centres at integers
    assert K[0, 1] == 0 and K[1, 0] == 0 and list(K[2]) == [0, 0, 1]


def test_auto_fit_portrait_uses_the_larger_side():
    K = intrinsics(480, 640, 35.0, 36.0)
    assert K[0, 0] == pytest.approx(35 / 36 * 640)
    assert (K[0, 2], K[1, 2]) == (239.5, 319.5)


def test_auto_fit_square():
    K = intrinsics(100, 100, 50.0, 36.0)
    assert K[0, 0] == pytest.approx(50 / 36 * 100)


def test_horizontal_fit():
    K = intrinsics(480, 640, 35.0, 36.0, sensor_fit="HORIZONTAL")
    assert K[0, 0] == pytest.approx(35 / 36 * 480)


def test_vertical_fit_uses_sensor_height():
    K = intrinsics(640, 480, 35.0, 36.0, sensor_height_mm=24.0, sensor_fit="VERTICAL")
    assert K[0, 0] == pytest.approx(35 / 24 * 480)
    K2 = intrinsics(640, 480, 35.0, 99.0, sensor_height_mm=20.0, sensor_fit="VERTICAL")
    assert K2[0, 0] == pytest.approx(35 / 20 * 480)  # sensor width is ignored


def test_field_of_view_matches_blender():
    # Blender: horizontal FOV (AUTO, landscape) = 2 atan(sensor_width / 2 / lens), across the full image
    w, h, lens, sensor = 320, 240, 28.0, 36.0
    K = intrinsics(w, h, lens, sensor)
    left, right = -0.5, w - 0.5  # outer edges of the outermost pixels
    fov = np.arctan((K[0, 2] - left) / K[0, 0]) + np.arctan((right - K[0, 2]) / K[0, 0])
    assert fov == pytest.approx(2 * np.arctan(sensor / 2 / lens))


@pytest.mark.parametrize(
    "w, h, fit, fitted",
    [
        (640, 480, "AUTO", 640),
        (480, 640, "AUTO", 640),
        (480, 640, "HORIZONTAL", 480),
        (640, 480, "VERTICAL", 480),
    ],
)
def test_shift_moves_principal_point_by_fitted_side(w, h, fit, fitted):
    base = intrinsics(w, h, 35.0, 36.0, sensor_fit=fit)
    K = intrinsics(w, h, 35.0, 36.0, sensor_fit=fit, shift_x=0.1, shift_y=-0.05)
    # shift_x > 0 moves the view right, so the optical axis appears left of centre;
    # shift_y < 0 moves the view down (Blender +Y up), so the axis appears above centre (smaller v)
    assert K[0, 2] == pytest.approx(base[0, 2] - 0.1 * fitted)
    assert K[1, 2] == pytest.approx(base[1, 2] - 0.05 * fitted)
    assert K[0, 0] == base[0, 0]


def test_sensor_fit_axis_and_invalid_fit():
    assert sensor_fit_axis(640, 480, "AUTO") == "x"
    assert sensor_fit_axis(480, 640, "AUTO") == "y"
    assert sensor_fit_axis(480, 640, "HORIZONTAL") == "x"
    assert sensor_fit_axis(640, 480, "VERTICAL") == "y"
    with pytest.raises(ValueError):
        intrinsics(640, 480, 35.0, 36.0, sensor_fit="DIAGONAL")


# ----------------------------------------------------------------------------------------- look_at

EYES = [
    ((0.6, -0.4, 0.5), (0.0, 0.0, 0.05)),
    ((-1, 2, 0.3), (0.1, -0.1, 0.0)),
    ((0.0, -1.0, 0.0), (0, 0, 0)),
    ((0.01, 0.0, 1.0), (0, 0, 0)),
]


@pytest.mark.parametrize("eye, target", EYES)
def test_look_at_frame(eye, target):
    m = look_at(eye, target)
    R = m[:3, :3]
    assert m.shape == (4, 4) and list(m[3]) == [0, 0, 0, 1]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)  # right-handed
    assert np.allclose(np.cross(R[:, 0], R[:, 1]), R[:, 2])
    assert np.allclose(m[:3, 3], eye)
    to_target = np.subtract(target, eye)
    assert np.allclose(R[:, 2], to_target / np.linalg.norm(to_target))  # +z points at the target
    assert abs(R[2, 0]) < 1e-9  # no roll: the image x axis is level


@pytest.mark.parametrize("eye, target", EYES)
def test_look_at_image_down_points_to_world_down(eye, target):
    R = look_at(eye, target)[:3, :3]
    assert R[2, 1] < 0  # +y (image down) has a component along world -Z
    # the world up vector, seen from the camera, points up in the image (negative v)
    up_cam = R.T @ np.array([0, 0, 1.0])
    assert up_cam[1] < 0


def test_look_at_straight_down_is_valid():
    m = look_at((0, 0, 1), (0, 0, 0))
    R = m[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3))
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R[:, 2], [0, 0, -1])


def test_look_at_known_frame():
    R = look_at((0, -2, 0), (0, 0, 0))[:3, :3]
    assert np.allclose(R[:, 0], [1, 0, 0])  # right = +X when looking along +Y
    assert np.allclose(R[:, 1], [0, 0, -1])  # down
    assert np.allclose(R[:, 2], [0, 1, 0])  # forward


# ----------------------------------------------------------------------------------------- project


def _to_camera(cam_to_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points -> camera frame (the inverse of a rigid cam_to_world)."""
    return (np.asarray(points, float) - cam_to_world[:3, 3]) @ cam_to_world[:3, :3]


def _pinhole(K: np.ndarray, w: int, h: int) -> Camera:
    return Camera(width=w, height=h, focal_mm=35.0, sensor_width_mm=36.0, K=K.tolist(), cam_to_world=np.eye(4).tolist())


@pytest.mark.parametrize("eye, target", EYES)
def test_points_on_optical_axis_project_to_principal_point(eye, target):
    K = intrinsics(320, 240, 35.0, 36.0, shift_x=0.05, shift_y=0.02)
    m = look_at(eye, target)
    t = np.array([0.1, 0.5, 1.0, 3.0])
    pc = _to_camera(m, m[:3, 3] + t[:, None] * m[:3, 2])
    assert np.allclose(project(pc, K, None), [[K[0, 2], K[1, 2]]] * 4, atol=1e-9)
    assert np.allclose(pc[:, 2], t)


def test_project_known_offsets():
    K = intrinsics(640, 480, 35.0, 36.0)
    m = look_at((0, -2, 0), (0, 0, 0))
    pc = _to_camera(m, np.array([[0.2, 0, 0], [0, 0, 0.2], [0, 2, 0.0]]))
    uv = project(pc, K, None)
    f = K[0, 0]
    assert np.allclose(uv[0], [K[0, 2] + f * 0.2 / 2, K[1, 2]])  # +X is image right
    assert np.allclose(uv[1], [K[0, 2], K[1, 2] - f * 0.2 / 2])  # +Z is image up
    assert np.allclose(pc[:, 2], [2, 2, 4])


# -------------------------------------------------------------------------------------- pixel rays


def test_pixel_rays_project_back_to_pixel_centres():
    w, h = 9, 7
    K = intrinsics(w, h, 30.0, 36.0, shift_x=0.03, shift_y=-0.02)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
    xy, ok = pixel_rays(uv, _pinhole(K, w, h))
    assert xy.shape == (w * h, 2) and ok.all()
    for t in (0.5, 2.0):  # every point along a pixel's ray lands back on the pixel centre
        assert np.allclose(project(t * np.column_stack([xy, np.ones(len(xy))]), K, None), uv, atol=1e-9)


def test_centre_pixel_ray_is_optical_axis():
    w, h = 11, 9  # odd sizes: a pixel centre lies exactly on the axis
    K = intrinsics(w, h, 35.0, 36.0)
    xy, _ = pixel_rays(np.array([[w // 2, h // 2]], float), _pinhole(K, w, h))
    assert np.allclose(xy, 0.0)


# --------------------------------------------------------------------------------------- blender


@pytest.mark.parametrize("eye, target", EYES)
def test_blender_round_trip_and_axes(eye, target):
    m = look_at(eye, target)
    b = to_blender_camera(m)
    assert np.allclose(from_blender_camera(b), m)
    assert np.allclose(b[:3, 3], m[:3, 3])  # same position
    assert np.allclose(-b[:3, 2], m[:3, 2])  # Blender looks along its local -Z
    assert np.allclose(b[:3, 1], -m[:3, 1])  # Blender +Y is image up
    assert np.allclose(b[:3, 0], m[:3, 0])  # x right in both
    assert np.linalg.det(b[:3, :3]) == pytest.approx(1.0)  # still a rotation
    fwd = -b[:3, 2]
    to_target = np.subtract(target, eye)
    assert np.allclose(fwd, to_target / np.linalg.norm(to_target))


def test_opencv_to_blender_is_involution():
    assert np.array_equal(OPENCV_TO_BLENDER @ OPENCV_TO_BLENDER, np.eye(4))
    rng = np.random.default_rng(0)
    b = np.eye(4)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    b[:3, :3] = q * np.sign(np.linalg.det(q))
    b[:3, 3] = rng.normal(size=3)
    assert np.allclose(to_blender_camera(from_blender_camera(b)), b)
