"""TransCG and ClearGrasp exports, checked against the layouts' specs on the synthetic dataset and (in the
render tier) on a real rendered one."""

from __future__ import annotations

import json
import math
import re
import shutil

import cv2
import numpy as np
import pytest
from conftest import decode, tiny_recipe

from generator.cli import main
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.shards import tar_bytes
from generator.export import EXPORTERS
from generator.export.cleargrasp import export_cleargrasp
from generator.export.transcg import export_transcg, transcg_intrinsics
from generator.image_codecs import encode_png, read_exr


def _read(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


@pytest.fixture(scope="module")
def transcg(tiny_dataset, tmp_path_factory):
    _, root, samples = tiny_dataset
    out = tmp_path_factory.mktemp("transcg") / "out"
    events = []
    summary = export_transcg(root, out, progress=events.append)
    return out, summary, samples, events


def _by_key(samples):
    return {s["__key__"]: s for s in samples}


@pytest.mark.parametrize("name", ["transcg", "cleargrasp"])
def test_registry_exports_each_depth_format(synthetic, tmp_path, name):
    """What `opacify export --format NAME` calls writes that format from the dataset's values: the first
    sample's colour image and ground-truth depth (and ClearGrasp's normals), read back from the files."""
    _, root, samples = synthetic
    out = tmp_path / name
    EXPORTERS[name](root, out)
    first = samples[0]
    if name == "transcg":
        keys = json.loads((out / "scene1" / "metadata.json").read_text())["opacify"]["keys"]
        folder = out / "scene1" / next(view for view, key in keys.items() if key == first["__key__"])
        np.testing.assert_array_equal(_read(folder / "rgb1.png")[..., ::-1], first["transparent"])
        mm = np.rint(first["depth"].astype(np.float64) * 1000).astype(np.uint16)
        np.testing.assert_array_equal(_read(folder / "depth1-gt.png"), mm)
    else:
        depth = read_exr(out / "depth-imgs-rectified" / "000000000-depth-rectified.exr")["RGB"]
        np.testing.assert_array_equal(depth[..., 1], first["depth"])
        normals = read_exr(out / "camera-normals" / "000000000-cameraNormals.exr")["RGB"]
        np.testing.assert_array_equal(normals, first["normal"] * np.array([1, -1, -1], np.float32))


def test_transcg_metadata_is_what_the_loader_reads(transcg):
    out, summary, samples, events = transcg
    top = json.loads((out / "metadata.json").read_text())
    scenes = sorted({s["meta"]["scene_index"] for s in samples})
    assert top["total_scenes"] == len(scenes) == summary["scenes"]
    assert top["train"] == list(range(1, len(scenes) + 1)) and top["test"] == []
    assert top["train_samples"] == len(samples) and top["test_samples"] == 0
    assert top["perspective_num"] == max(sum(s["meta"]["scene_index"] == i for s in samples) for i in scenes)
    # replay the official loader (Galaxies99/TransCG datasets/transcg.py): every listed file exists
    for name in ("1-camIntrinsics-D435.npy", "2-camIntrinsics-L515.npy", "camIntrinsics-D435.npy"):
        K = np.load(out / "camera_intrinsics" / name)
        assert K.shape == (3, 3) and K.dtype == np.float64
    found = []
    for scene_id in top["train"]:
        meta = json.loads((out / f"scene{scene_id}" / "metadata.json").read_text())
        assert meta["split"] == "train" and meta["type"] in ("cluttered", "isolated")
        assert meta["L515_valid_perspective_list"] == []
        for view in meta["D435_valid_perspective_list"]:
            folder = out / f"scene{scene_id}" / str(view)
            for f in ("rgb1.png", "depth1.png", "depth1-gt.png", "depth1-gt-mask.png"):
                assert (folder / f).is_file(), folder / f
            found.append(meta["opacify"]["keys"][str(view)])
    assert sorted(found) == sorted(s["__key__"] for s in samples)
    assert [e["event"] for e in events] == ["start"] + ["sample"] * len(samples)


def test_transcg_files_match_the_spec(transcg):
    out, _, samples, _ = transcg
    by_key = _by_key(samples)
    for scene_dir in sorted(out.glob("scene*")):
        smeta = json.loads((scene_dir / "metadata.json").read_text())
        for view, key in smeta["opacify"]["keys"].items():
            s, folder = by_key[key], scene_dir / view
            meta = s["meta"]
            assert int(view) == meta["view_index"]
            rgb = _read(folder / "rgb1.png")
            assert rgb.dtype == np.uint8 and rgb.shape == (meta["height"], meta["width"], 3)
            np.testing.assert_array_equal(rgb[..., ::-1], s["transparent"])
            gt = _read(folder / "depth1-gt.png")
            assert gt.dtype == np.uint16 and gt.shape == s["depth"].shape
            # millimetres: within 0.5 mm of the metre GT, 0 exactly where there is no surface
            np.testing.assert_array_equal(gt == 0, s["depth"] == 0)
            assert np.abs(gt.astype(np.float64) / 1000 - s["depth"]).max() <= 0.0005 + 1e-6
            assert 100 < gt[gt > 0].min() and gt.max() < 5000  # tabletop: 0.1 m .. 5 m in mm
            raw = _read(folder / "depth1.png")
            assert raw.dtype == np.uint16 and raw.shape == gt.shape
            assert np.all(raw[s["mask_tr"] > 0] == 0)  # no depth_raw member: glass returns nothing
            seen = (s["mask_tr"] == 0) & (gt > 0)
            opaque = seen & (raw > 0)
            assert opaque.sum() > 0.6 * seen.sum()  # off the glass the sensor mostly returns depth
            assert np.median(np.abs(raw[opaque].astype(float) - gt[opaque])) < 5  # mm: noise, not an offset
            mask = _read(folder / "depth1-gt-mask.png")
            assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
            ids = [o["id"] for o in meta["objects"] if o["transparent"]]
            np.testing.assert_array_equal(mask > 0, np.isin(s["mask_obj"], ids))
            assert np.all(mask[s["mask_tr"] > 0] == 255)  # M_tr is inside the transparent-object mask
            expect_K = transcg_intrinsics(meta["K"], meta["width"], meta["height"])
            np.testing.assert_allclose(np.load(folder / "camIntrinsics.npy"), expect_K)
            for o in meta["objects"]:
                pose = np.load(folder / "pose" / f"{o['id']}.npy")
                expect = np.linalg.inv(np.array(meta["cam_to_world"])) @ np.array(o["object_to_world"])
                np.testing.assert_allclose(pose, expect, atol=1e-9)
    top = json.loads((out / "metadata.json").read_text())
    first = next(s for s in samples if s["__key__"] == samples[0]["__key__"])
    m = first["meta"]
    expect_K = transcg_intrinsics(m["K"], m["width"], m["height"])
    np.testing.assert_allclose(np.load(out / "camera_intrinsics" / "1-camIntrinsics-D435.npy"), expect_K)
    assert top["opacify"]["intrinsics_for_size"] == [1280, 720]
    assert top["opacify"]["image_sizes"] == [[m["width"], m["height"]]]
    assert top["opacify"]["intrinsics_uniform"] == all(np.allclose(s["meta"]["K"], m["K"]) for s in samples)


def test_transcg_uses_depth_raw_member_when_present(synthetic, tmp_path):
    """A dataset whose samples carry depth_raw.png: the export copies it into depth1.png."""
    _, root, samples = synthetic
    src = tmp_path / "with_raw"
    shutil.copytree(root / "meshes", src / "meshes")
    manifest = read_manifest(root)
    raws, tars = {}, []
    for shard in manifest["shards"]:
        members = []
        for sample in read_samples(root):
            if sample["__key__"] not in shard["keys"]:
                continue
            sample = {k: v for k, v in sample.items() if k == "__key__" or not k.startswith("__")}
            raw = np.random.default_rng(len(raws)).integers(1, 3000, (72, 96)).astype(np.uint16)
            raws[sample["__key__"]] = raw
            sample["depth_raw.png"] = encode_png(raw)
            members.append(sample)
        (src / shard["path"]).parent.mkdir(parents=True, exist_ok=True)
        (src / shard["path"]).write_bytes(tar_bytes(members))
        tars.append(shard["path"])
    (src / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "out"
    summary = export_transcg(src, out)
    assert summary["raw_depth"] == ["depth_raw.png"]
    for scene_dir in out.glob("scene*"):
        for view, key in json.loads((scene_dir / "metadata.json").read_text())["opacify"]["keys"].items():
            np.testing.assert_array_equal(_read(scene_dir / view / "depth1.png"), raws[key])
    assert len(raws) == len(samples) and tars


def test_cleargrasp_files_match_the_spec(tiny_dataset, tmp_path):
    _, root, samples = tiny_dataset
    out = tmp_path / "cg"
    summary = export_cleargrasp(root, out)
    assert summary["samples"] == len(samples)
    pattern = {
        "rgb-imgs": r"\d{9}-rgb\.jpg",
        "depth-imgs-rectified": r"\d{9}-depth-rectified\.exr",
        "camera-normals": r"\d{9}-cameraNormals\.exr",
        "segmentation-masks": r"\d{9}-segmentation-mask\.png",
        "json-files": r"\d{9}-masks\.json",
    }
    for folder, rx in pattern.items():
        names = sorted(p.name for p in (out / folder).iterdir() if p.is_file())
        assert len(names) == len(samples) and all(re.fullmatch(rx, n) for n in names), (folder, names)
    for i, s in enumerate(samples):  # export order = dataset order
        stem, meta = f"{i:09d}", s["meta"]
        info = json.loads((out / "json-files" / f"{stem}-masks.json").read_text())
        assert info["opacify"]["key"] == s["__key__"]
        rgb = _read(out / "rgb-imgs" / f"{stem}-rgb.jpg")
        assert rgb.dtype == np.uint8 and rgb.shape == s["transparent"].shape
        assert np.abs(rgb[..., ::-1].astype(int) - s["transparent"]).mean() < 6  # JPEG q95
        depth = read_exr(out / "depth-imgs-rectified" / f"{stem}-depth-rectified.exr")
        assert set(depth) == {"RGB"}  # channels R, G, B (ClearGrasp's exr_loader reads R)
        assert depth["RGB"].dtype == np.float32
        np.testing.assert_array_equal(depth["RGB"][..., 0], s["depth"])  # metres, z-depth
        np.testing.assert_array_equal(depth["RGB"][..., 2], s["depth"])
        n = read_exr(out / "camera-normals" / f"{stem}-cameraNormals.exr")["RGB"]
        np.testing.assert_allclose(n, s["normal"] * np.array([1, -1, -1], np.float32), atol=1e-6)
        facing = s["depth"] > 0
        assert np.mean(n[facing][:, 2] > 0) > 0.95  # ClearGrasp frame: z towards the camera
        assert np.allclose(np.linalg.norm(n[facing], axis=1), 1, atol=1e-3)
        seg = _read(out / "segmentation-masks" / f"{stem}-segmentation-mask.png")
        assert seg.dtype == np.uint8 and seg.ndim == 2
        ids = {o["id"] for o in meta["objects"] if o["transparent"]}
        assert set(np.unique(seg)) - {0} <= ids and set(np.unique(seg)) - {0}
        assert set(info["variants"]["masks_and_poses_by_pixel_value"]) == {str(i) for i in ids}
        K = np.array(meta["K"])
        fov = info["camera"]["field_of_view"]
        assert meta["width"] / 2 / math.tan(fov["x_axis_rads"] / 2) == pytest.approx(K[0, 0])
        assert meta["height"] / 2 / math.tan(fov["y_axis_rads"] / 2) == pytest.approx(K[1, 1])
        assert (info["image"]["width_px"], info["image"]["height_px"]) == (meta["width"], meta["height"])
        cam = np.array(info["camera"]["world_pose"]["matrix_4x4"])
        np.testing.assert_allclose(cam[:3, 3], np.array(meta["cam_to_world"])[:3, 3])
        np.testing.assert_allclose(cam[:3, 2], -np.array(meta["cam_to_world"])[:3, 2], atol=1e-9)  # Blender -Z forward
        w, x, y, z = info["camera"]["world_pose"]["rotation"]["quaternion"]
        assert w * w + x * x + y * y + z * z == pytest.approx(1)
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(R, cam[:3, :3], atol=1e-6)


def test_cli_export(synthetic, tmp_path):
    _, root, samples = synthetic
    out = tmp_path / "tcg"
    assert main(["export", str(root), "--format", "transcg", str(out)]) == 0
    assert (out / "metadata.json").is_file()
    assert main(["export", str(root), "--format", "transcg", str(out)]) == 2  # not empty, no --overwrite
    assert main(["export", str(root), "--format", "transcg", str(out), "--overwrite"]) == 0
    assert main(["export", str(root), "--format", "cleargrasp", str(tmp_path / "cg")]) == 0
    assert len(list((tmp_path / "cg" / "rgb-imgs").iterdir())) == len(samples)
    assert main(["export", str(root), "--format", "nope", str(tmp_path / "x")]) == 2


# -- intrinsics as the loaders read them, checked through normals -------------------------------------
#
# TransCG (Galaxies99/TransCG, utils/functions.py): `get_xyz(depth, fx, fy, cx, cy, original_size=(1280,
# 720))` documents the intrinsics as those of an image of `original_size` and rescales them to the depth
# map's size (fx, cx by w / 1280; fy, cy by h / 720); `get_surface_normal_from_xyz` takes the normal as
# the cross product of the xyz map's image-x and image-y gradients (forward differences). The dataset
# class passes camera_intrinsics/1-camIntrinsics-D435.npy unchanged, the depth PNGs resized (nearest) to
# its working `image_size`. LIDF (NVlabs/implicit_depth), the usual reader of the ClearGrasp layout,
# builds K from the json's field of view and image size (cx = W / 2) and scales it by working / image size.

RENDER_320 = {"width": 320, "height": 240, "samples": 2}  # not 1280x720, and not 16:9


def _dataset_320(kind: str, tmp):
    recipe = tiny_recipe(render=RENDER_320, samples=2, camera={"focal_mm": [32, 32]})
    out = tmp.mktemp(f"{kind}_320")
    if kind == "synthetic":
        from synthetic import write_dataset

        write_dataset(recipe, out)
    else:
        from generator.run.pipeline import run

        summary = run(recipe, out)
        assert summary.failed == 0, summary.failures
    return recipe, out, [decode(s) for s in read_samples(out)]


@pytest.fixture(scope="module", params=["synthetic", pytest.param("rendered", marks=pytest.mark.render)])
def dataset_320(request, tmp_path_factory):
    """A 320x240 dataset of fixed focal length: z-buffer pixels (fast tier) and a real render."""
    return _dataset_320(request.param, tmp_path_factory)


def _points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    v, u = np.indices(depth.shape, dtype=np.float64)  # pixel centres at integer indices
    return np.stack([(u - cx) * depth / fx, (v - cy) * depth / fy, depth], axis=-1)


def _gradient_normals(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit cross product of the forward differences along image x and y, and where the three depths
    are valid and continuous (< 2 % jumps: finite differences across an occlusion mean nothing)."""
    dx, dy = np.zeros_like(points), np.zeros_like(points)
    dx[:, :-1] = points[:, 1:] - points[:, :-1]
    dy[:-1] = points[1:] - points[:-1]
    n = np.cross(dx, dy)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    z = points[..., 2]
    smooth = np.zeros(z.shape, bool)
    here, right, below = z[:-1, :-1], z[:-1, 1:], z[1:, :-1]
    jump = np.maximum(np.abs(right - here), np.abs(below - here)) / np.maximum(here, 1e-9)
    smooth[:-1, :-1] = (here > 0) & (right > 0) & (below > 0) & (jump < 0.02)
    return n, smooth


def _median_angle_deg(normals: np.ndarray, reference: np.ndarray, where: np.ndarray) -> float:
    cos = np.clip(np.sum(normals * reference, axis=-1), -1.0, 1.0)
    return float(np.degrees(np.median(np.arccos(cos[where]))))


def _resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(image, size, interpolation=cv2.INTER_NEAREST)


def _transcg_normal_error(K_file: np.ndarray, depth: np.ndarray, normal: np.ndarray, size) -> float:
    """Median angle between normal.exr and the normals TransCG's loader computes at working `size`."""
    w, h = size
    sx, sy = w / 1280, h / 720  # the loader's rescaling from its documented original size
    fx, fy, cx, cy = K_file[0, 0] * sx, K_file[1, 1] * sy, K_file[0, 2] * sx, K_file[1, 2] * sy
    n, smooth = _gradient_normals(_points(_resize_nearest(depth, size), fx, fy, cx, cy))
    # the cross product of +x and +y gradients points away from the camera; normal.exr faces it
    return _median_angle_deg(n, -_resize_nearest(normal, size), smooth)


@pytest.mark.parametrize("scale", [1, 2], ids=["working_size_rendered", "working_size_halved"])
def test_transcg_loader_normals_agree_with_normal_exr(dataset_320, tmp_path, scale):
    """K read from the export, rescaled from 1280x720 to the loader's working size, depth -> points ->
    normals: < 1 degree (median) from normal.exr on a 320x240 dataset; the rendered-size K (what an
    export that ignores the loader's scaling writes) is 15+ degrees off."""
    recipe, root, samples = dataset_320
    out = tmp_path / "tcg"
    export_transcg(root, out)
    K_file = np.load(out / "camera_intrinsics" / "1-camIntrinsics-D435.npy")
    size = (recipe.render.width // scale, recipe.render.height // scale)
    by_key = _by_key(samples)
    for scene_dir in sorted(out.glob("scene*")):
        for view, key in json.loads((scene_dir / "metadata.json").read_text())["opacify"]["keys"].items():
            s = by_key[key]
            np.testing.assert_allclose(np.load(scene_dir / view / "camIntrinsics.npy"), K_file)
            gt_mm = _read(scene_dir / view / "depth1-gt.png")
            np.testing.assert_array_equal(gt_mm, np.rint(s["depth"].astype(np.float64) * 1000))
            # normals from the metre depth that depth1-gt.png rounds: whole millimetres alone put
            # forward-difference normals 5-9 degrees off at 320x240, whatever K is
            depth = s["depth"].astype(np.float64)
            assert _transcg_normal_error(K_file, depth, s["normal"], size) < 1.0, key
            rendered_K = np.asarray(s["meta"]["K"])  # K of the rendered size, unscaled
            assert _transcg_normal_error(rendered_K, depth, s["normal"], size) > 5.0, key


def test_transcg_intrinsics_round_trip_through_the_loader_scaling():
    """At a working size equal to the rendered one the loader's rescaling gives back K exactly."""
    K = np.array([[281.5, 0, 159.5], [0, 283.0, 119.5], [0, 0, 1]])
    stored = transcg_intrinsics(K, 320, 240)
    np.testing.assert_allclose(stored, [[1126.0, 0, 638.0], [0, 849.0, 358.5], [0, 0, 1]])
    np.testing.assert_allclose(np.diag([320 / 1280, 240 / 720, 1]) @ stored, K)


@pytest.mark.parametrize("scale", [1, 2], ids=["working_size_rendered", "working_size_halved"])
def test_cleargrasp_json_intrinsics_give_the_stored_normals(dataset_320, tmp_path, scale):
    """K built as LIDF builds it from json-files (fov, image size; cx = W / 2) and scaled to the working
    size, depth -> points -> normals: < 1 degree (median) from camera-normals/*.exr (ClearGrasp frame)."""
    recipe, root, samples = dataset_320
    out = tmp_path / "cg"
    export_cleargrasp(root, out, rgb="png")
    size = (recipe.render.width // scale, recipe.render.height // scale)
    for i in range(len(samples)):
        stem = f"{i:09d}"
        info = json.loads((out / "json-files" / f"{stem}-masks.json").read_text())
        fov, image = info["camera"]["field_of_view"], info["image"]
        img_w, img_h = image["width_px"], image["height_px"]
        sx, sy = size[0] / img_w, size[1] / img_h
        fx = img_w / 2 / math.tan(fov["x_axis_rads"] / 2) * sx
        fy = img_h / 2 / math.tan(fov["y_axis_rads"] / 2) * sy
        depth = read_exr(out / "depth-imgs-rectified" / f"{stem}-depth-rectified.exr")["RGB"][..., 0]
        normal = read_exr(out / "camera-normals" / f"{stem}-cameraNormals.exr")["RGB"]
        points = _points(_resize_nearest(depth.astype(np.float64), size), fx, fy, img_w / 2 * sx, img_h / 2 * sy)
        n, smooth = _gradient_normals(points)  # OpenCV frame, pointing away from the camera
        towards_camera_cleargrasp = n * np.array([-1.0, 1.0, 1.0])  # -(x, -y, -z)
        assert _median_angle_deg(towards_camera_cleargrasp, _resize_nearest(normal, size), smooth) < 1.0, stem
