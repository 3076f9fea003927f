"""`opacify benchmark depth-completion`: real-frame readers on frames the tests write in
ClearGrasp's and TransCG's layouts, resampling to the model's camera checked against an independent
projection, metric aggregation equal to `opacify eval`, refusals of bad input (exit 2), and, where
torch is installed, a 2-step training run end to end (resumed bit for bit)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import render_fixture, tiny_recipe

from generator.benchmark.figures import error_sheet, loss_plot, write_report
from generator.benchmark.frames import BenchmarkInputError, Frame, fill_holes, to_camera
from generator.benchmark.real import layout_of, read_real
from generator.benchmark.scoring import baseline_predictions, score
from generator.benchmark.synthetic import read_dataset
from generator.cli.app import main
from generator.export.transcg import export_transcg, transparent_object_mask
from generator.image_codecs import write_exr

DC_OUTPUTS = ["transparent", "mask_obj", "mask_tr", "depth", "depth_raw"]


def dc_recipe():
    return tiny_recipe(samples=4, outputs=DC_OUTPUTS, sensor_depth={"model": "rule"})


@pytest.fixture(scope="module")
def dc_synthetic(tmp_path_factory):
    from synthetic import write_dataset

    return write_dataset(dc_recipe(), tmp_path_factory.mktemp("dc_synthetic"))


@render_fixture(scope="module")
def dc_rendered(tmp_path_factory):
    from generator.run.pipeline import run

    out = tmp_path_factory.mktemp("dc_rendered")
    summary = run(dc_recipe(), out)
    assert summary.failed == 0, summary.failures
    return out


@pytest.fixture(params=["dc_synthetic", pytest.param("dc_rendered", marks=pytest.mark.render)])
def dc_dataset(request) -> Path:
    return request.getfixturevalue(request.param)


def write_cleargrasp(folder: Path, frames: list[Frame], K_scale: float = 2.0, intrinsics: bool = True) -> Path:
    """Frames in ClearGrasp's real layout, one camera folder per frame (each its own K), with a
    camera_intrinsics.yaml written for an image K_scale times larger."""
    for i, f in enumerate(frames):
        camera = folder / f"cam{i}"
        camera.mkdir(parents=True, exist_ok=True)
        stem = camera / f"{i:09d}"
        cv2.imwrite(f"{stem}-transparent-rgb-img.jpg", f.rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
        write_exr(f"{stem}-transparent-depth-img.exr", {c: f.raw for c in "RGB"})
        write_exr(f"{stem}-opaque-depth-img.exr", {c: f.gt for c in "RGB"})
        cv2.imwrite(f"{stem}-mask.png", (f.mask_tr * 255).astype(np.uint8))
        if intrinsics:
            K, (w, h) = f.K * K_scale, f.size
            (camera / "camera_intrinsics.yaml").write_text(
                f"camera_name: 'D435'\nxres: {round(w * K_scale)}\nyres: {round(h * K_scale)}\n"
                f"fx: {K[0, 0]}\nfy: {K[1, 1]}\ncx: {K[0, 2]}\ncy: {K[1, 2]}\n"
            )
    return folder


def test_cleargrasp_reader(dc_dataset, tmp_path):
    frames = read_dataset(dc_dataset)
    real = read_real(write_cleargrasp(tmp_path / "real-test", frames), "test")
    assert layout_of(tmp_path) == "cleargrasp" and len(real) == len(frames)
    for f, r in zip(frames, real, strict=True):
        np.testing.assert_array_equal(r.raw, f.raw)
        np.testing.assert_array_equal(r.gt, f.gt)
        np.testing.assert_array_equal(r.mask_tr, f.mask_tr)
        jpg = tmp_path / "real-test" / f"{r.name}-transparent-rgb-img.jpg"
        np.testing.assert_array_equal(r.rgb, cv2.imread(str(jpg))[..., ::-1])  # RGB order
        assert np.abs(r.rgb.mean((0, 1)) - f.rgb.mean((0, 1))).max() < 2.0  # JPEG q100 of the same picture
        np.testing.assert_allclose(r.K, f.K, rtol=1e-9)  # the yaml's 2x K scaled to the image
        assert r.mask_obj is None and r.name.startswith("cam")


def test_transcg_reader_reads_opacify_export(dc_dataset, tmp_path):
    export_transcg(dc_dataset, tmp_path / "transcg")
    frames = {f.name: f for f in read_dataset(dc_dataset)}
    real = read_real(tmp_path / "transcg", "train")
    meta = json.loads((tmp_path / "transcg" / "metadata.json").read_text())
    assert len(real) == len(frames) == meta["train_samples"]
    keys = {}
    for scene in meta["train"]:
        scene_meta = json.loads((tmp_path / "transcg" / f"scene{scene}" / "metadata.json").read_text())
        keys.update({f"scene{scene}/{v}/1": k for v, k in scene_meta["opacify"]["keys"].items()})
    from generator.dataset.reader import read_samples
    from generator.export.transcg import decode_sample

    decoded = {s["key"]: s for s in (decode_sample(x) for x in read_samples(dc_dataset))}
    for r in real:
        f, s = frames[keys[r.name]], decoded[keys[r.name]]
        np.testing.assert_array_equal(r.rgb, f.rgb)
        np.testing.assert_array_equal(r.raw, f.raw)  # uint16 mm both ways
        assert np.abs(r.gt - f.gt).max() <= 0.0005 + 1e-7  # GT rounded to the millimetre
        np.testing.assert_array_equal(r.mask_tr, transparent_object_mask(s["mask_obj"], s["mask_tr"], s["meta"]))
        np.testing.assert_allclose(r.K, f.K, rtol=1e-9)
    with pytest.raises(BenchmarkInputError, match="no frames found"):
        read_real(tmp_path / "transcg", "test")


def test_to_camera_lands_points_where_the_target_camera_projects_them():
    """Points placed at source pixels by K_src land where an independent projection with K_dst puts them."""
    K_src = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    K_dst = np.array([[50.0, 0, 40], [0, 50.0, 30], [0, 0, 1]])
    rng = np.random.default_rng(0)
    gt, raw = np.zeros((96, 128), np.float32), np.zeros((96, 128), np.float32)
    points = []
    for _ in range(40):
        u, v = 2 * rng.integers(0, 64), 2 * rng.integers(0, 48)  # even pixels map onto target pixels
        z = rng.uniform(0.3, 2.0)
        gt[v, u] = raw[v, u] = z
        points.append(z * np.linalg.inv(K_src) @ [u, v, 1.0])
    frame = Frame("f", np.full((96, 128, 3), 120, np.uint8), raw, gt, gt > 0, K=K_src)
    out = to_camera(frame, K_dst, (80, 60))
    assert out.size == (80, 60) and np.allclose(out.K, K_dst)
    for X in points:
        u, v, _ = K_dst @ X / X[2]
        u, v = round(u), round(v)
        if 0 <= u < 80 and 0 <= v < 60:
            assert out.gt[v, u] == pytest.approx(X[2], abs=1e-6) and out.mask_tr[v, u]
    assert np.count_nonzero(out.gt) == sum(
        0 <= (K_dst @ X / X[2])[0] < 79.5 and 0 <= (K_dst @ X / X[2])[1] < 59.5 for X in points
    )
    # x' = 0.5 x + 8, y' = 0.5 y + 6: the source covers columns 8-71 and rows 6-53 (colour blurs half a pixel)
    assert np.all(out.rgb[8:52, 10:70] == 120)  # area averaging keeps a flat colour flat
    assert np.all(out.rgb[:, 73:] == 0) and np.all(out.rgb[:5] == 0) and np.all(out.rgb[56:] == 0)
    assert to_camera(frame, K_src, (128, 96)) is frame


def test_fill_holes():
    depth = np.full((48, 64), 0.8, np.float32)
    depth[10:30, 20:40] = 0
    filled = fill_holes(depth)
    np.testing.assert_allclose(filled, 0.8, atol=1e-6)
    ramp = np.tile(np.linspace(0.5, 1.5, 64, dtype=np.float32), (48, 1))
    holed = ramp.copy()
    holed[:, 30:34] = 0
    out = fill_holes(holed)
    assert np.all(out > 0) and np.array_equal(out[holed > 0], ramp[holed > 0])
    assert np.abs(out[:, 30:34] - ramp[:, 30:34]).max() < 0.05


def test_scores_match_opacify_eval(dc_synthetic, tmp_path):
    from generator.report.evaluate import evaluate

    frames = read_dataset(dc_synthetic)
    predictions = baseline_predictions(frames)["filled"]
    for f, p in zip(frames, predictions, strict=True):
        np.save(tmp_path / f"{f.name}.npy", p)
    ours = score(frames, predictions)
    theirs = evaluate(tmp_path, dc_synthetic)["regions"]
    assert set(ours) == {"tr", "obj", "all"}
    for region, metrics in ours.items():
        assert metrics == theirs[region], region


def test_report(dc_synthetic, tmp_path):
    frames = read_dataset(dc_synthetic)
    results = {m: score(frames, p) for m, p in baseline_predictions(frames).items()}
    summary = {
        "config": {},
        "datasets": {},
        "camera": {"K": frames[0].K.tolist(), "size": list(frames[0].size)},
        "real": {"folder": "x", "layout": "cleargrasp", "frames": len(frames)},
        "results": results,
        "gain_vs_raw": {"filled": {"tr_rmse": 0.5, "all_rmse": 0.25}},
    }
    sheet = error_sheet(frames[0], {"raw": frames[0].raw, "filled": fill_holes(frames[0].raw)})
    assert sheet.shape == (2 * frames[0].rgb.shape[0], 4 * frames[0].rgb.shape[1], 3)
    assert loss_plot({"a": list(np.geomspace(1, 0.01, 100))}).shape == (320, 640, 3)
    page = write_report(tmp_path, summary, {"f": sheet}, {"a": [1.0, 0.5]}).read_text()
    assert (
        "Ω_tr RMSE 50.0 % lower, whole-image RMSE 25.0 % lower" in page
        and "filled" in page
        and page.count("data:image/png") == 2
    )
    assert (
        json.loads((tmp_path / "results.json").read_text())["results"]["raw"]["tr"]["rmse"]
        == results["raw"]["tr"]["rmse"]
    )


# -- bad input: exit 2, naming what is missing ------------------------------------------------


def bench(*args: str) -> int:
    return main(["benchmark", "depth-completion", *args])


def test_real_folder_in_neither_layout(dc_synthetic, tmp_path, capsys):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "img.jpg").write_bytes(b"x")
    assert bench("--train", str(dc_synthetic), "--real", str(tmp_path / "photos"), "--out", str(tmp_path / "o")) == 2
    err = capsys.readouterr().err
    assert "neither a ClearGrasp real folder" in err and "TransCG" in err


def test_dataset_without_depth_raw(synthetic, dc_synthetic, tmp_path, capsys):
    real = write_cleargrasp(tmp_path / "real", read_dataset(dc_synthetic)[:1])
    assert bench("--train", str(synthetic[1]), "--real", str(real), "--out", str(tmp_path / "o")) == 2
    err = capsys.readouterr().err
    assert "lacks ['depth_raw.png']" in err and "sensor_depth" in err


def test_mismatched_size_without_intrinsics(dc_synthetic, tmp_path, capsys):
    real = write_cleargrasp(tmp_path / "real", read_dataset(dc_synthetic)[:1], intrinsics=False)
    args = ("--train", str(dc_synthetic), "--real", str(real), "--out", str(tmp_path / "o"))
    assert bench(*args, "--size", "320x180") == 2
    assert "no intrinsics to resample it by" in capsys.readouterr().err


def test_depth_in_the_wrong_unit_and_missing_companions(dc_synthetic, tmp_path):
    frames = read_dataset(dc_synthetic)[:1]
    real = write_cleargrasp(tmp_path / "real", frames)
    write_exr(real / "cam0" / "000000000-opaque-depth-img.exr", {c: frames[0].gt * 1000 for c in "RGB"})
    with pytest.raises(BenchmarkInputError, match="opaque-depth-img.exr: median depth .* wrong unit"):
        read_real(real)
    (real / "cam0" / "000000000-mask.png").unlink()
    with pytest.raises(BenchmarkInputError, match="000000000-mask.png"):
        read_real(real)


def test_bad_flags(dc_synthetic, tmp_path, capsys):
    assert bench("--real", str(tmp_path), "--size", "big") == 2
    err = capsys.readouterr().err
    assert "--size" in err and "--train/--compare" in err


# -- training (torch present) -------------------------------------------------------------------


@pytest.mark.slow
def test_two_step_training_end_to_end(dc_dataset, tmp_path, capsys):
    real = write_cleargrasp(tmp_path / "real", read_dataset(dc_dataset)[:2])
    out = tmp_path / "run"
    args = ["--train", str(dc_dataset), "--real", str(real), "--out", str(out), "--size", "96x72"]
    assert bench(*args, "--steps", "2", "--batch", "2", "--device", "cpu") == 0
    summary = json.loads((out / "results.json").read_text())
    assert set(summary["results"]) == {"raw", "filled", f"model: {dc_dataset.name}"}
    frames = [to_camera(f, np.asarray(summary["camera"]["K"]), (96, 72)) for f in read_real(real)]
    assert summary["results"]["raw"] == json.loads(json.dumps(score(frames, [f.raw for f in frames])))
    assert (
        (out / "report.html").is_file() and (out / "loss.png").is_file() and len(list((out / "errors").iterdir())) == 2
    )
    assert "Ω_tr" in capsys.readouterr().out


@pytest.mark.slow
def test_training_resumes_bit_for_bit(dc_synthetic, tmp_path):
    from generator.benchmark.config import TrainConfig
    from generator.benchmark.training import TrainData, pick_device, train

    data = TrainData.of(read_dataset(dc_synthetic), val_frames=2)
    config = TrainConfig(steps=4, batch=2, checkpoint_every=2, crop=(64, 48))
    straight = train(data, config, tmp_path / "a", pick_device("cpu")).losses

    def stop_at_3(step, loss):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(data, config, tmp_path / "b", pick_device("cpu"), on_step=stop_at_3)
    resumed = train(data, config, tmp_path / "b", pick_device("cpu")).losses
    assert resumed == straight and len(straight) == 4
    with pytest.raises(BenchmarkInputError, match="steps=4 there, 5 here"):
        train(
            data, TrainConfig(steps=5, batch=2, checkpoint_every=2, crop=(64, 48)), tmp_path / "b", pick_device("cpu")
        )


@pytest.mark.slow
def test_compare_trains_one_model_per_dataset_on_the_same_pixels(dc_synthetic, tmp_path):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(dc_synthetic, other)
    real = write_cleargrasp(tmp_path / "real", read_dataset(dc_synthetic)[:1])
    args = ["--compare", str(dc_synthetic), str(other), "--real", str(real), "--out", str(tmp_path / "run")]
    assert bench(*args, "--size", "96x72", "--steps", "2", "--batch", "2", "--device", "cpu") == 0
    summary = json.loads((tmp_path / "run" / "results.json").read_text())
    models = [m for m in summary["results"] if m.startswith("model: ")]
    assert models == [f"model: {dc_synthetic.name}", "model: other"]
    # same data, seed and budget: the two models agree, and both were scored on the same pixels
    a, b = (summary["results"][m] for m in models)
    assert a == b and set(summary["datasets"]) == {dc_synthetic.name, "other"}


def test_network_is_scale_equivariant_and_starts_as_hole_filling():
    """The same picture of a scene twice as far gives twice the depth; an untrained network returns
    the hole-filled raw depth (its head starts at zero)."""
    import torch

    from generator.benchmark.model import DepthUNet

    torch.manual_seed(0)
    x = torch.randn(2, 5, 45, 80)
    x[:, 4] = (torch.rand(2, 45, 80) > 0.3).float()
    x[:, 3] = torch.rand(2, 45, 80) + 0.5
    net = DepthUNet(8).eval()
    assert torch.allclose(net(x), x[:, 3], atol=1e-6)
    torch.nn.init.normal_(net.head.weight, std=0.1)
    far = x.clone()
    far[:, 3] *= 2
    assert torch.allclose(net(far), 2 * net(x), rtol=1e-5, atol=1e-6)


def test_run_folder_names_stay_distinct():
    from generator.benchmark.depth_completion import _names

    assert _names([Path("/a/dc"), Path("/b/dc"), Path("/c/dc"), Path("/x")]) == ["dc", "dc-2", "dc-3", "x"]
