"""The ArUco pose plate: a thin plate whose top carries a grid of cv2.aruco markers.

Plate frame: origin at the centre of the plate's bottom face, x right / y up as the texture is
seen from above (image top = +y), z up; the top face is at z = thickness. The texture image spans
the top face exactly; markers sit at whole texture pixels, so the recorded corners are exact.

The texture's white and black are matte print albedos (PAPER_ALBEDO, INK_ALBEDO), not 1 and 0: an
albedo-1 white under the recipes' environments (1.6-2.6x the sRGB clip level on the plate) saturates
the 8-bit image, and a clipped white side moves every black/white edge into the black, so cv2.aruco
would find the corners ~1.2 px inside the recorded ones.

Corner order is OpenCV's detector order: the marker image's top-left, top-right, bottom-right,
bottom-left. Pure numpy + OpenCV, no bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from generator.image_codecs import srgb8
from generator.scene.description import Camera
from generator.scene.view.camera import pixel_rays, project

# Linear albedos of the plate's white and black: the white dark enough to stay below the 8-bit clip
# level under recipes/marker_plate.yaml's brightest environments (it renders at <= 0.77 linear, 95th
# percentile), with a 25:1 contrast for the detector. Blender reads the PNG as sRGB-encoded.
PAPER_ALBEDO, INK_ALBEDO = 0.3, 0.012


def aruco_dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass
class Plate:
    size: tuple[float, float]  # x, y extent of the plate (metres)
    thickness: float
    png: bytes  # the top-face texture
    markers: list[dict]  # [{id, corners_plate: 4x3}] detector order
    free_half: float  # half side of the square left free for objects (centred), metres


def cells(rows: int, cols: int, layout: str) -> list[tuple[int, int]]:
    """(row, col) of the marker cells, row 0 at the top (+y), row by row."""
    out = []
    for r in range(rows):
        for c in range(cols):
            ring = r in (0, rows - 1) or c in (0, cols - 1)
            if layout == "grid" or ring:
                out.append((r, c))
    return out


def make_plate(m) -> Plate:
    """The plate of a recipe `markers` section (recipe.Markers)."""
    dictionary = aruco_dictionary(m.dictionary)
    n_dict = dictionary.bytesList.shape[0]
    bits = dictionary.markerSize + 2  # + the black border, one bit wide
    marker_px = bits * m.pixels_per_bit
    ppm = marker_px / m.size_m  # texture pixels per metre
    pitch_px = marker_px + int(round(m.spacing_m * ppm))
    margin_px = int(round(m.margin_m * ppm))
    width_px = 2 * margin_px + m.cols * marker_px + (m.cols - 1) * (pitch_px - marker_px)
    height_px = 2 * margin_px + m.rows * marker_px + (m.rows - 1) * (pitch_px - marker_px)
    layout = cells(m.rows, m.cols, m.layout)
    if m.count is not None:
        layout = layout[: m.count]
    ids = list(m.ids) if m.ids else list(range(len(layout)))
    layout = layout[: len(ids)]
    if max(ids) >= n_dict:
        raise ValueError(f"marker id {max(ids)} is not in {m.dictionary} ({n_dict} markers)")
    image = np.full((height_px, width_px), 255, np.uint8)
    sx, sy = width_px / ppm, height_px / ppm
    markers = []
    for marker_id, (r, c) in zip(ids, layout, strict=False):  # `count` may leave fewer cells than ids
        x0, y0 = margin_px + c * pitch_px, margin_px + r * pitch_px  # texture pixel of the top-left corner
        image[y0 : y0 + marker_px, x0 : x0 + marker_px] = cv2.aruco.generateImageMarker(
            dictionary, marker_id, marker_px, 1
        )
        px = np.array([[x0, y0], [x0 + marker_px, y0], [x0 + marker_px, y0 + marker_px], [x0, y0 + marker_px]], float)
        xy = np.column_stack([px[:, 0] / ppm - sx / 2, sy / 2 - px[:, 1] / ppm])
        markers.append(
            {"id": int(marker_id), "corners_plate": np.column_stack([xy, np.full(4, m.thickness_m)]).tolist()}
        )
    ink, paper = (int(v) for v in srgb8(np.array([INK_ALBEDO, PAPER_ALBEDO])))
    levels = np.array([ink] * 128 + [paper] * 128, np.uint8)
    ok, png = cv2.imencode(".png", levels[image])  # generateImageMarker draws 0 / 255
    assert ok
    if m.layout == "border" and m.rows > 2 and m.cols > 2:
        inner = min(sx, sy) / 2 - (m.margin_m + m.size_m + m.spacing_m / 2)
    else:
        inner = min(sx, sy) / 2
    return Plate((sx, sy), m.thickness_m, png.tobytes(), markers, max(inner, 0.0))


def plate_mesh(plate: Plate) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=[plate.size[0], plate.size[1], plate.thickness])
    mesh.apply_translation([0, 0, plate.thickness / 2])
    return mesh


def plate_meta(dictionary: str, plate: Plate, plate_to_world: np.ndarray, object_id: int, texture: str) -> dict:
    """The meta.json `markers` entry: corners in world coordinates, detector order."""
    m = np.asarray(plate_to_world, float)
    out = []
    for marker in plate.markers:
        c = np.asarray(marker["corners_plate"])
        out.append({"id": marker["id"], "corners_world": (c @ m[:3, :3].T + m[:3, 3]).tolist()})
    return {
        "dictionary": dictionary,
        "plate_to_world": m.tolist(),
        "plate_object_id": object_id,
        "plate_size_m": list(plate.size),
        "thickness_m": plate.thickness,
        "texture": texture,
        "corner_order": "top-left, top-right, bottom-right, bottom-left of the marker image (cv2.aruco)",
        "markers": out,
    }


def detect(image_rgb: np.ndarray, dictionary: str) -> list[tuple[int, np.ndarray]]:
    """cv2.aruco markers in an RGB image: [(id, corners 4x2 in detector order)], sub-pixel corners."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY))
    return [(int(i), c.reshape(4, 2)) for c, i in zip(corners, np.ravel(ids) if ids is not None else [], strict=True)]


def recorded_detections(image_rgb: np.ndarray, meta: dict) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The plate markers detected in a sample's image that its meta.json records:
    [(id, detected corners 4x2 px, recorded `corners_world` 4x3)], in detection order."""
    recorded = {m["id"]: np.asarray(m["corners_world"], np.float64) for m in meta["markers"]["markers"]}
    return [(i, c, recorded[i]) for i, c in detect(image_rgb, meta["markers"]["dictionary"]) if i in recorded]


def corner_offsets(image_rgb: np.ndarray, meta: dict) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The detected markers of a sample next to where its labels put them: [(id, detected 4x2,
    projected 4x2)], `corners_world` projected with the stored pose, K, distortion and housing."""
    camera = Camera.model_validate(meta["scene"]["camera"])
    w2c = np.linalg.inv(np.asarray(meta["cam_to_world"], np.float64))
    return [
        (i, found, project(world @ w2c[:3, :3].T + w2c[:3, 3], camera.K, camera.distortion, camera.housing))
        for i, found, world in recorded_detections(image_rgb, meta)
    ]


def camera_pose_from_image(image_rgb: np.ndarray, meta: dict) -> tuple[np.ndarray | None, int]:
    """The pose tracking of Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations" (§2.1)
    on one sample: detect the plate's markers in the image, turn their
    corners into scene rays (meta.json's K, distortion and flat-port housing) and solve PnP with
    RANSAC against the recorded corners. Returns (cam_to_world in OpenCV axes or None, markers found)."""
    found = recorded_detections(image_rgb, meta)
    if len(found) < 2:
        return None, len(found)
    camera = Camera.model_validate(meta["scene"]["camera"])
    rays, ok = pixel_rays(np.concatenate([c for _, c, _ in found]), camera)
    world = np.concatenate([w for _, _, w in found])
    rays, world = rays[ok], world[ok]
    eye3, none = np.eye(3), np.zeros(5)
    tol = 2.0 / float(camera.K[0][0])  # 2 px, in normalized ray coordinates
    good, rvec, tvec, _ = cv2.solvePnPRansac(world, rays, eye3, none, reprojectionError=tol)
    if not good:
        return None, len(found)
    rvec, tvec = cv2.solvePnPRefineLM(world, rays, eye3, none, rvec, tvec)
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return np.linalg.inv(w2c), len(found)


def pose_error(estimated: np.ndarray, true: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, camera position error as a fraction of its distance to `target`)."""
    R = estimated[:3, :3].T @ true[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    distance = np.linalg.norm(true[:3, 3] - target)
    return angle, float(np.linalg.norm(estimated[:3, 3] - true[:3, 3]) / distance)
