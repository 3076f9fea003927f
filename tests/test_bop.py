"""BOP export checked against the BOP format spec (bop_toolkit docs/bop_datasets_format.md).

bop_toolkit_lib is not on PyPI (it installs from git only), so the files are checked here against
the spec: keys, units (mm), dtypes, and that R, t reproject the model vertices onto the masks. Each
export runs on a synthetic dataset and (render tier) on a Cycles one."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh
from conftest import tiny_recipe

from generator.codecs import read_exr_bytes
from generator.dataset.reader import read_samples
from generator.export import EXPORTERS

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
        rgb = cv2.imread(str(folder / "rgb" / f"{im:06d}.png"))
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
            assert gi["px_count_all"] == mask.sum() and gi["px_count_visib"] == visib.sum()
            assert gi["visib_fract"] == pytest.approx(visib.sum() / max(mask.sum(), 1))
            if mask.sum() < 30:
                continue
            pc = models[g["obj_id"]] @ R.T + t
            uv = pc @ K.T
            uv = uv[:, :2] / uv[:, 2:]
            ui, vi = np.rint(uv).astype(int).T
            inside = (ui >= 0) & (vi >= 0) & (ui < mask.shape[1]) & (vi < mask.shape[0])
            on = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))[vi[inside], ui[inside]] > 0
            assert on.mean() > 0.98, on.mean()
            x, y, w, h = gi["bbox_obj"]
            assert mask[y : y + h, x : x + w].sum() == mask.sum()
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
