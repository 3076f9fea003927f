"""BOP export checked against the BOP format spec (bop_toolkit docs/bop_datasets_format.md) and the
conventions bop_toolkit's scripts read it with.

bop_toolkit_lib is not on PyPI (it installs from git only), so the files are checked here against
the spec: keys, units (mm), dtypes, and that R, t reproject the model vertices onto the masks. The
toolkit's conventions are re-implemented independently: its renderers sample pixel (x, y) at
(x + 0.5, y + 0.5) through cam_K (renderer_vispy's projection), bboxes are [x, y, max - min, max - min]
(misc.calc_2d_bbox), px_count_all / bbox_obj count the silhouette on a canvas one image size beyond
each border and a pixel is visible where the model's distance is within 15 mm of the scene's, or the
scene has no depth (calc_gt_info.py, visibility.py "bop19"). Each export runs on a synthetic dataset
and (render tier) on a Cycles one."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh
from conftest import tiny_recipe
from raycast import intersect

from generator.cli import main
from generator.dataset.reader import read_samples
from generator.export import EXPORTERS
from generator.image_codecs import decode_png, read_exr_bytes

ONE_SAMPLE = {"samples": 1, "views_per_scene": 1}
# the export writes every model as ASCII PLY (about 0.5 s each): the synthetic scenes hold 2 vessels and the table
FEW_OBJECTS = {**ONE_SAMPLE, "transparent": {"count": [2, 2]}, "distractors": {"count": [0, 0]}}


@pytest.fixture(scope="module", params=["synthetic", pytest.param("rendered", marks=pytest.mark.render)])
def plain_dataset(request, tmp_path_factory):
    """A dataset without per-object passes: one synthetic sample, or the session's rendered dataset."""
    from synthetic import write_dataset

    if request.param == "rendered":
        return request.getfixturevalue("rendered")[1]
    return write_dataset(tiny_recipe(**FEW_OBJECTS), tmp_path_factory.mktemp("bop_plain"))


@pytest.fixture(scope="module", params=["synthetic", pytest.param("cycles", marks=pytest.mark.render)])
def per_object_dataset(request, tmp_path_factory):
    from synthetic import write_dataset

    outputs = ["transparent", "mask_obj", "depth", "per_object"]
    out = tmp_path_factory.mktemp(f"bop_src_{request.param}")
    if request.param == "synthetic":
        write_dataset(tiny_recipe(**FEW_OBJECTS, outputs=outputs), out)
    else:
        from generator.run.pipeline import run

        assert run(tiny_recipe(**ONE_SAMPLE, outputs=outputs), out).failed == 0
    return out


def _check_bop(src, out, summary):
    assert (out / "camera.json").is_file()
    for path in (out / "models").iterdir():  # models_eval: what bop_toolkit's evaluation loads
        assert (out / "models_eval" / path.name).read_bytes() == path.read_bytes()
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert set(info) == {str(i) for i in range(1, summary["objects"] + 1)}
    models = {}
    for oid, mi in info.items():
        assert set(mi) >= {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}
        mesh = trimesh.load(out / "models" / f"obj_{int(oid):06d}.ply", process=False)
        v = np.asarray(mesh.vertices)
        np.testing.assert_allclose(v.min(0), [mi["min_x"], mi["min_y"], mi["min_z"]], atol=1e-3)
        assert 5 < mi["diameter"] < 1000  # mm: objects are centimetres to decimetres
        models[int(oid)] = v
    samples = {
        (json.loads(s["meta.json"])["scene_index"], json.loads(s["meta.json"])["view_index"]): s
        for s in read_samples(src)
    }
    checked = 0
    for (sid, im), s in samples.items():
        folder = out / summary["split"] / f"{sid:06d}"
        gt = json.loads((folder / "scene_gt.json").read_text())[str(im)]
        cam = json.loads((folder / "scene_camera.json").read_text())[str(im)]
        ginfo = json.loads((folder / "scene_gt_info.json").read_text())[str(im)]
        K = np.array(cam["cam_K"]).reshape(3, 3)
        depth = cv2.imread(str(folder / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        ref = read_exr_bytes(s["depth.exr"])["Z"]
        np.testing.assert_allclose(depth * cam["depth_scale"] / 1000.0, ref, atol=1e-4 + 0.5e-4)
        rgb = cv2.imread(str(folder / "rgb" / f"{im:06d}.jpg"))  # split type pbr: JPEG (dataset_params)
        assert rgb.shape[:2] == depth.shape
        assert len(gt) == len(ginfo)
        for k, (g, gi) in enumerate(zip(gt, ginfo, strict=True)):
            assert set(g) == {"cam_R_m2c", "cam_t_m2c", "obj_id"} and len(g["cam_R_m2c"]) == 9
            assert set(gi) == {
                "bbox_obj",
                "bbox_visib",
                "px_count_all",
                "px_count_valid",
                "px_count_visib",
                "visib_fract",
            }
            R, t = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"])
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
            assert 100 < t[2] < 5000  # mm
            mask = cv2.imread(str(folder / "mask" / f"{im:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            visib = cv2.imread(str(folder / "mask_visib" / f"{im:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            assert not np.any(visib & ~mask)
            assert gi["px_count_all"] >= mask.sum() and gi["px_count_visib"] == visib.sum()  # all: + truncated part
            assert gi["visib_fract"] == pytest.approx(visib.sum() / max(gi["px_count_all"], 1))
            if mask.sum() < 30:
                continue
            pc = models[g["obj_id"]] @ R.T + t
            uv = pc @ K.T
            uv = uv[:, :2] / uv[:, 2:]
            ui, vi = np.floor(uv).astype(int).T  # cam_K: pixel x spans [x, x + 1), its centre at x + 0.5
            inside = (ui >= 0) & (vi >= 0) & (ui < mask.shape[1]) & (vi < mask.shape[0])
            on = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))[vi[inside], ui[inside]] > 0
            assert on.mean() > 0.98, on.mean()
            x, y, w, h = gi["bbox_obj"]  # w = max - min: the box's last column is x + w
            assert mask[max(y, 0) : y + h + 1, max(x, 0) : x + w + 1].sum() == mask.sum()
            checked += 1
    assert checked > 0


def test_bop_export_rasterized_masks(plain_dataset, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](plain_dataset, out)
    assert summary["amodal_masks"] == ["rasterized mesh silhouettes"]
    _check_bop(plain_dataset, out, summary)


def test_bop_export_per_object_masks(per_object_dataset, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](per_object_dataset, out)
    assert summary["amodal_masks"] == ["per_object passes"]
    _check_bop(per_object_dataset, out, summary)


TOOLKIT_DELTA_MM = 15.0  # the visibility tolerance of calc_gt_masks.py / calc_gt_info.py


@pytest.fixture(scope="module")
def larger_dataset(tmp_path_factory):
    """Two views of one synthetic scene at 160x120: objects big enough for an IoU to mean something."""
    from synthetic import write_dataset

    recipe = tiny_recipe(samples=2, views_per_scene=2, render={"width": 160, "height": 120})
    return write_dataset(recipe, tmp_path_factory.mktemp("bop_larger"))


def _toolkit_depth(tri: np.ndarray, K: np.ndarray, xs: range, ys: range, tile: int = 8) -> np.ndarray:
    """z-depth (mm, 0 = no hit) of triangles tri (T,3,3, camera frame, mm) at pixels ys x xs, each sampled
    where bop_toolkit's renderer samples it: at its centre (x + 0.5, y + 0.5) through K. Ray casts, tiled
    so that each tile meets only the triangles whose projected box reaches it."""
    uv = tri @ K.T
    uv = uv[..., :2] / uv[..., 2:]
    lo, hi = uv.min(1), uv.max(1)
    K_inv = np.linalg.inv(K)
    depth = np.zeros((len(ys), len(xs)))
    for j in range(0, len(ys), tile):
        for i in range(0, len(xs), tile):
            px, py = np.meshgrid(np.asarray(xs[i : i + tile]) + 0.5, np.asarray(ys[j : j + tile]) + 0.5)
            near = (hi[:, 0] >= px.min()) & (lo[:, 0] <= px.max()) & (hi[:, 1] >= py.min()) & (lo[:, 1] <= py.max())
            if near.any():
                dirs = np.stack([px.ravel(), py.ravel(), np.ones(px.size)], 1) @ K_inv.T
                t, _ = intersect(np.zeros(3), dirs, tri[near])
                depth[j : j + tile, i : i + tile] = np.where(np.isfinite(t), t, 0).reshape(px.shape)
    return depth


def _misc_bbox(xs: np.ndarray, ys: np.ndarray) -> list[int]:
    """bop_toolkit's bbox rule (misc.calc_2d_bbox): [x, y, max - min, max - min]."""
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def _recompute_like_bop_toolkit(out, summary):
    """Per GT instance: the export's masks and counts next to those recomputed from the exported models,
    cam_K, poses and depth PNGs with bop_toolkit's conventions (see the module docstring)."""
    cam0 = json.loads((out / "camera.json").read_text())
    w, h = cam0["width"], cam0["height"]
    models = {}
    for path in sorted((out / "models").glob("obj_*.ply")):
        mesh = trimesh.load(path, process=False)
        models[int(path.stem[4:])] = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    records = []
    for folder in sorted((out / summary["split"]).iterdir()):
        scene_gt = json.loads((folder / "scene_gt.json").read_text())
        cameras = json.loads((folder / "scene_camera.json").read_text())
        infos = json.loads((folder / "scene_gt_info.json").read_text())
        for im, gts in scene_gt.items():
            K = np.array(cameras[im]["cam_K"]).reshape(3, 3)
            scene_mm = cv2.imread(str(folder / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED).astype(float)
            scene_mm *= cameras[im]["depth_scale"]
            u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
            ray_length = np.linalg.norm(np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T, axis=-1)
            for gt_id, (gt, info) in enumerate(zip(gts, infos[im], strict=True)):
                R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
                tri = models[gt["obj_id"]] @ R.T + t
                uv = tri.reshape(-1, 3) @ K.T
                uv = uv[:, :2] / uv[:, 2:]
                xs = range(max(int(np.floor(uv[:, 0].min())) - 1, -w), min(int(np.ceil(uv[:, 0].max())) + 1, 2 * w))
                ys = range(max(int(np.floor(uv[:, 1].min())) - 1, -h), min(int(np.ceil(uv[:, 1].max())) + 1, 2 * h))
                canvas = _toolkit_depth(tri, K, xs, ys)  # the 3w x 3h canvas of calc_gt_info.py, cropped
                model_mm = np.zeros((h, w))
                x0, y0 = max(xs.start, 0), max(ys.start, 0)
                x1, y1 = min(xs.stop, w), min(ys.stop, h)
                if x1 > x0 and y1 > y0:
                    model_mm[y0:y1, x0:x1] = canvas[y0 - ys.start : y1 - ys.start, x0 - xs.start : x1 - xs.start]
                d_diff = (model_mm - scene_mm) * ray_length  # distances along the pixel's ray
                visib = (model_mm > 0) & ((d_diff <= TOOLKIT_DELTA_MM) | (scene_mm == 0))
                cy, cx = np.nonzero(canvas > 0)
                vy, vx = np.nonzero(visib)
                name = f"{int(im):06d}_{gt_id:06d}.png"
                ours = cv2.imread(str(folder / "mask" / name), cv2.IMREAD_UNCHANGED) > 0
                ours_visib = cv2.imread(str(folder / "mask_visib" / name), cv2.IMREAD_UNCHANGED) > 0
                records.append(
                    {
                        "iou": _iou(ours, model_mm > 0),
                        "iou_visib": _iou(ours_visib, visib),
                        "visib": (info["px_count_visib"], int(visib.sum())),
                        "all": (info["px_count_all"], len(cx)),
                        "bbox_obj": (
                            info["bbox_obj"],
                            _misc_bbox(cx + xs.start, cy + ys.start) if len(vx) else [-1] * 4,
                        ),
                        "bbox_visib": (info["bbox_visib"], _misc_bbox(vx, vy) if len(vx) else [-1] * 4),
                    }
                )
    return records


def _assert_toolkit_agrees(records, min_px=100):
    """IoU >= 0.99 and counts within 1 % on every instance of at least min_px pixels, bboxes within 1 px."""
    big = [r for r in records if r["all"][1] >= min_px]
    assert big, "no instance large enough to compare"
    ious = np.array([(r["iou"], r["iou_visib"]) for r in big])
    print(f"bop_toolkit conventions: {len(big)} instances, IoU mean {ious.mean(0)}, min {ious.min(0)}")
    for r in big:
        assert r["iou"] >= 0.99 and r["iou_visib"] >= 0.99, r
        for ours, theirs in (r["visib"], r["all"]):
            assert abs(ours - theirs) <= 0.01 * theirs, r
        for ours, theirs in (r["bbox_obj"], r["bbox_visib"]):
            assert np.abs(np.subtract(ours, theirs)).max() <= 1, r


def test_masks_and_counts_match_bop_toolkit_conventions(larger_dataset, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](larger_dataset, out)
    records = _recompute_like_bop_toolkit(out, summary)
    _assert_toolkit_agrees(records)
    # the z-buffered synthetic dataset samples pixel centres exactly: the masks agree to the pixel
    assert all(r["iou"] == 1.0 for r in records)


@pytest.mark.render
def test_masks_and_counts_match_bop_toolkit_conventions_on_a_render(rendered, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](rendered[1], out)
    _assert_toolkit_agrees(_recompute_like_bop_toolkit(out, summary))


def test_masks_from_per_object_passes_match_bop_toolkit_conventions(per_object_dataset, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](per_object_dataset, out)
    _assert_toolkit_agrees(_recompute_like_bop_toolkit(out, summary), min_px=50)


def test_cam_K_puts_pixel_centres_where_bop_toolkit_does(plain_dataset, tmp_path):
    out = tmp_path / "bop"
    summary = EXPORTERS["bop"](plain_dataset, out)
    meta = json.loads(next(iter(read_samples(plain_dataset)))["meta.json"])
    K = np.array(meta["K"])
    folder = out / summary["split"] / f"{meta['scene_index']:06d}"
    cam_K = np.array(json.loads((folder / "scene_camera.json").read_text())[str(meta["view_index"])]["cam_K"])
    np.testing.assert_allclose(cam_K.reshape(3, 3), K + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    camera = json.loads((out / "camera.json").read_text())
    assert (camera["cx"], camera["cy"]) == (K[0, 2] + 0.5, K[1, 2] + 0.5)
    assert (camera["fx"], camera["fy"], camera["depth_scale"]) == (K[0, 0], K[1, 1], 0.1)


def test_layout_follows_dataset_params_for_the_split_type(plain_dataset, tmp_path):
    """Split type pbr (`train_pbr`): rgb/*.jpg (dataset_params' rgb_ext), at high quality; any other split
    keeps the PNG bytes. test_targets_bop19.json lists each image's objects at least 10 % visible."""
    samples = [(json.loads(s["meta.json"]), s) for s in read_samples(plain_dataset)]
    pbr = EXPORTERS["bop"](plain_dataset, tmp_path / "pbr")
    test = EXPORTERS["bop"](plain_dataset, tmp_path / "test", split="test")
    assert pbr["split"] == "train_pbr" and test["split"] == "test"
    for meta, s in samples:
        scene, im = f"{meta['scene_index']:06d}", meta["view_index"]
        jpg = cv2.imread(str(tmp_path / "pbr" / "train_pbr" / scene / "rgb" / f"{im:06d}.jpg"))[..., ::-1]
        png = decode_png(s["transparent.png"])[..., :3]
        psnr = 10 * np.log10(255.0**2 / np.mean((jpg.astype(float) - png) ** 2))
        assert psnr > 35, psnr
        assert (tmp_path / "test" / "test" / scene / "rgb" / f"{im:06d}.png").read_bytes() == s["transparent.png"]
        assert not list((tmp_path / "pbr" / "train_pbr" / scene / "rgb").glob("*.png"))
    for out, split in ((tmp_path / "pbr", "train_pbr"), (tmp_path / "test", "test")):
        targets = json.loads((out / "test_targets_bop19.json").read_text())
        expected = []
        for folder in sorted((out / split).iterdir()):
            gts = json.loads((folder / "scene_gt.json").read_text())
            infos = json.loads((folder / "scene_gt_info.json").read_text())
            for im in sorted(gts, key=int):
                visible = [g["obj_id"] for g, i in zip(gts[im], infos[im], strict=True) if i["visib_fract"] >= 0.1]
                expected += [
                    {"im_id": int(im), "inst_count": visible.count(o), "obj_id": o, "scene_id": int(folder.name)}
                    for o in sorted(set(visible))
                ]
        assert targets == expected and targets


@pytest.mark.render
def test_distorted_export_warns_on_the_command_line(tmp_path, capsys):
    from generator.run.pipeline import run

    distortion = {"model": "opencv", "coeffs": [-0.32, 0.12, 0.002, -0.0015, -0.02]}
    src = tmp_path / "src"
    recipe = tiny_recipe(**ONE_SAMPLE, camera={"distortion": distortion}, render={"width": 64, "height": 48})
    assert run(recipe, src).failed == 0
    capsys.readouterr()
    assert main(["export", str(src), "--format", "bop", str(tmp_path / "bop")]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "warning: distortion opencv" in err and "BOP has no lens model" in err, err
