"""`opacify benchmark segmentation`: the mask scores against values worked out by hand (and the boundary
F against an independent distance-transform count), the colour baseline's fit, refusals of bad input
(exit 2, naming the member or the file), and, where torch is installed, a 3-step training run end to
end through the CLI, eval-only `--model` reproducing its scores, `--compare`, and training resumed to
the same checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import tiny_recipe
from test_benchmark import DC_OUTPUTS, write_cleargrasp

from generator.benchmark.figures import MASK_FALSE, MASK_HIT, MASK_MISSED, mask_overlay
from generator.benchmark.frames import Frame, to_camera
from generator.benchmark.masks import (
    ColourBaseline,
    boundary_f,
    boundary_map,
    fit_colour_baseline,
    mean_scores,
    region_scores,
    score_masks,
)
from generator.benchmark.real import read_real
from generator.benchmark.synthetic import read_dataset
from generator.cli.app import main


def seg(*args: str) -> int:
    return main(["benchmark", "segmentation", *args])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Six z-buffer samples with the depth benchmark's outputs (so real-layout frames can be written from
    them): with --val-frames 1 the last one is held out."""
    from synthetic import write_dataset

    recipe = tiny_recipe(samples=6, outputs=DC_OUTPUTS, sensor_depth={"model": "rule"})
    return write_dataset(recipe, tmp_path_factory.mktemp("seg"))


@pytest.fixture(scope="module")
def real(dataset, tmp_path_factory) -> Path:
    return write_cleargrasp(tmp_path_factory.mktemp("seg_real") / "real-test", read_dataset(dataset)[:2])


def _half(width: int, size: int = 20) -> np.ndarray:
    """A size x size mask whose first ``width`` columns are glass."""
    mask = np.zeros((size, size), bool)
    mask[:, :width] = True
    return mask


# -- the scores, by hand ------------------------------------------------------------------------------------


def test_region_scores_by_hand():
    gt = _half(10)  # 200 pixels
    assert region_scores(_half(14), gt) == {"iou": 200 / 280, "precision": 200 / 280, "recall": 1.0}
    assert region_scores(_half(5), gt) == {"iou": 0.5, "precision": 1.0, "recall": 0.5}
    square, shifted = np.zeros((30, 30), bool), np.zeros((30, 30), bool)
    square[5:15, 5:15], shifted[5:15, 10:20] = True, True  # 50 of 100 pixels shared, 150 in the union
    assert region_scores(shifted, square) == {"iou": 1 / 3, "precision": 0.5, "recall": 0.5}
    nothing = np.zeros_like(gt)
    assert region_scores(nothing, gt) == {"iou": 0.0, "precision": None, "recall": 0.0}
    assert region_scores(gt, nothing) == {"iou": 0.0, "precision": 0.0, "recall": None}
    assert region_scores(nothing, nothing) == {"iou": 1.0, "precision": None, "recall": None}


def test_boundary_map_is_davis_seg2bmap():
    """A half plane's boundary is its last glass column; a 10 x 10 square's is a closed 40-pixel ring
    (its own bottom row and right column, the row above and the column left of it, and their corner)."""
    assert np.array_equal(np.argwhere(boundary_map(_half(10)))[:, 1], np.full(20, 9))
    square = np.zeros((30, 30), bool)
    square[5:15, 5:15] = True
    ring = np.zeros_like(square)
    ring[4, 4:15] = ring[14, 5:15] = ring[5:15, 4] = ring[5:15, 14] = True
    assert np.array_equal(boundary_map(square), ring) and ring.sum() == 40
    assert not boundary_map(np.ones((8, 8), bool)).any()  # the image's edge is no boundary


def test_boundary_f_by_hand():
    gt = _half(10)  # boundary: column 9
    assert boundary_f(_half(12), gt)["f"] == 1.0  # 2 px off: within the 3 px
    assert boundary_f(_half(13), gt)["f"] == 1.0  # 3 px: the disk's edge counts
    assert boundary_f(_half(14), gt) == {"precision": 0.0, "recall": 0.0, "f": 0.0}  # 4 px: nothing matches
    assert boundary_f(_half(12), gt, tolerance=1)["f"] == 0.0
    dot = _half(12)
    dot[5, 17] = True  # a one-pixel blob far from column 9: 4 more boundary pixels, none matched
    assert boundary_f(dot, gt) == {"precision": 20 / 24, "recall": 1.0, "f": pytest.approx(10 / 11)}
    nothing = np.zeros_like(gt)
    assert boundary_f(nothing, gt) == {"precision": 1.0, "recall": 0.0, "f": 0.0}
    assert boundary_f(nothing, nothing)["f"] == 1.0


def test_boundary_f_agrees_with_a_distance_transform():
    """On random blobs: a boundary pixel is matched when the other boundary is within 3 px (Euclidean),
    counted here with scipy's exact distance transform instead of a dilation."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(3)
    for _ in range(5):
        a, b = (cv2.GaussianBlur(rng.random((48, 64)), (0, 0), 4) > 0.5 for _ in range(2))
        pa, pb = boundary_map(a), boundary_map(b)
        to_b, to_a = distance_transform_edt(~pb), distance_transform_edt(~pa)
        precision, recall = (to_b[pa] <= 3).mean(), (to_a[pb] <= 3).mean()
        got = boundary_f(a, b)
        assert got["precision"] == pytest.approx(precision) and got["recall"] == pytest.approx(recall)
        assert got["f"] == pytest.approx(2 * precision * recall / (precision + recall))


def test_means_skip_undefined_scores():
    frames = [Frame(f"f{i}", np.zeros((20, 20, 3), np.uint8), None, None, _half(10)) for i in range(2)]
    scores = score_masks(frames, [np.zeros((20, 20), bool), _half(14)])
    assert scores["frames"]["f0"] == {"iou": 0.0, "precision": None, "recall": 0.0, "boundary_f": 0.0}
    assert scores["mean"] == {"iou": 100 / 280, "precision": 200 / 280, "recall": 0.5, "boundary_f": 0.0}
    assert mean_scores([{"iou": None, "precision": None, "recall": None, "boundary_f": None}])["iou"] is None


def _textured(glass_textured: bool, seed: int) -> Frame:
    """Grey 128 with a checkerboard (mean 127.5) either on the glass or around it."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((48, 64), bool)
    top, left = int(rng.integers(4, 20)), int(rng.integers(4, 30))
    mask[top : top + 20, left : left + 24] = True
    checker = (np.indices((48, 64)).sum(0) % 2 * 255).astype(np.uint8)
    textured = mask if glass_textured else ~mask
    rgb = np.where(textured, checker, 128).astype(np.uint8)
    return Frame(f"t{seed}", np.repeat(rgb[..., None], 3, -1), None, None, mask)


def test_colour_baseline_fit_picks_the_side_and_scores_what_it_predicts():
    for glass_textured in (True, False):
        frames = [_textured(glass_textured, s) for s in range(3)]
        colour, iou = fit_colour_baseline(frames, sigmas=(1.0, 4.0))
        assert colour.above is glass_textured and iou == pytest.approx(1.0, abs=0.02)
        predicted = score_masks(frames, [colour.predict(f.rgb) for f in frames])["mean"]["iou"]
        assert predicted == pytest.approx(iou, abs=1e-12)  # the sorted-count fit agrees with the masks
        assert ColourBaseline.of(json.loads(json.dumps(colour.to_dict()))) == colour


def test_mask_overlay_colours():
    rgb = np.full((2, 2, 3), 100, np.uint8)
    pred, gt = np.array([[1, 1], [0, 0]], bool), np.array([[1, 0], [1, 0]], bool)
    out = mask_overlay(rgb, pred, gt).astype(int)
    for (y, x), colour in (((0, 0), MASK_HIT), ((0, 1), MASK_FALSE), ((1, 0), MASK_MISSED)):
        assert np.abs(out[y, x] - (0.35 * 70 + 0.65 * np.array(colour))).max() <= 1
    assert tuple(out[1, 1]) == (70, 70, 70)


# -- bad input: exit 2, naming what is missing -------------------------------------------------------------


@pytest.mark.parametrize(
    ("outputs", "missing"), [(["transparent", "depth"], "mask_tr.png"), (["mask_tr"], "transparent.png")]
)
def test_dataset_without_a_member_it_trains_on(outputs, missing, real, tmp_path, capsys):
    from synthetic import write_dataset

    bare = write_dataset(tiny_recipe(samples=1, outputs=outputs), tmp_path / "bare")
    assert seg("--train", str(bare), "--real", str(real), "--out", str(tmp_path / "o")) == 2
    err = capsys.readouterr().err
    assert f"--train {bare}: the dataset lacks ['{missing}']" in " ".join(err.split())


def test_bad_flags(tmp_path, capsys):
    assert seg("--real", str(tmp_path), "--dice-weight", "-1", "--steps", "0") == 2
    err = capsys.readouterr().err
    assert "--dice-weight" in err and "--steps" in err and "--train/--compare" in err


@pytest.mark.slow
def test_without_torch_the_cli_starts_and_names_the_extra(dataset, real, tmp_path):
    """torch blocked (as where the train extra is not installed): the CLI and the driver import, and a
    training run stops with exit 2 before writing anything."""
    args = ["benchmark", "segmentation", "--train", str(dataset), "--real", str(real), "--out", str(tmp_path / "o")]
    code = f"import sys; sys.modules['torch'] = None; from generator.cli.app import main; sys.exit(main({args!r}))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 2 and "pip install -e '.[train]'" in run.stderr and not (tmp_path / "o").exists()


def test_foreign_model_files_are_refused_naming_the_file(dataset, real, tmp_path, capsys):
    torch = pytest.importorskip("torch", reason="model files need the train extra (PyTorch)")
    from generator.benchmark.checkpoint import save_mask_model, save_model
    from generator.benchmark.model import GatedDepthNet, MaskUNet

    K, size = np.array([[80.0, 0, 48], [0, 80.0, 36], [0, 0, 1]]), (96, 72)
    colour = {"sigma": 2.0, "threshold": 8.0, "above": True}
    depth = save_model(tmp_path / "depth.pt", GatedDepthNet(4), 4, K, size, {"name": "d"})
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    misfit = save_mask_model(tmp_path / "misfit.pt", MaskUNet(4), 4, K, size, colour, {})
    state = torch.load(misfit, weights_only=True)
    torch.save(state | {"width": 8}, misfit)
    (tmp_path / "cut.pt").write_bytes(
        save_mask_model(tmp_path / "ok.pt", MaskUNet(4), 4, K, size, colour, {}).read_bytes()[:500]
    )
    expected = {
        depth: "a depth-completion model, not a segmentation one",
        tmp_path / "other.pt": "not an Opacify segmentation model",
        misfit: "its weights do not fit the mask-unet network of width 8",
        tmp_path / "cut.pt": "not a readable model file",
        tmp_path / "absent.pt": "no such file",
    }
    for path, why in expected.items():
        assert seg("--model", str(path), "--real", str(real), "--out", str(tmp_path / "o"), "--device", "cpu") == 2
        assert f"--model {path}: {why}" in " ".join(capsys.readouterr().err.split())


# -- training (torch present) ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(dataset, real, tmp_path_factory):
    """`--train DATASET`, 3 steps, one held-out frame: (run folder, its results.json)."""
    pytest.importorskip("torch", reason="the network needs the train extra (PyTorch)")
    out = tmp_path_factory.mktemp("seg_run") / "run"
    args = ["--train", str(dataset), "--real", str(real), "--out", str(out), "--size", "96x72", "--device", "cpu"]
    # 3 steps at lr 0.05: a network that marks some glass (after 2 it marks none, and eval-only would
    # reproduce that trivially); the held-out frame prefers step 2
    flags = ("--steps", "3", "--batch", "2", "--lr", "0.05", "--val-frames", "1", "--checkpoint-every", "1")
    assert seg(*args, *flags) == 0
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_short_training_end_to_end(trained, dataset, real):
    from generator.benchmark.checkpoint import load_mask_model
    from generator.benchmark.mask_training import predict_masks
    from generator.benchmark.segmentation import real_in_camera

    out, summary = trained
    name = dataset.name
    assert list(summary["results"]) == ["background", f"colour: {name}", f"model: {name}"]
    for result in summary["results"].values():
        assert set(result["mean"]) == {"iou", "precision", "recall", "boundary_f"} and len(result["frames"]) == 2
    assert summary["results"]["background"]["mean"] == {"iou": 0.0, "precision": None, "recall": 0.0, "boundary_f": 0.0}
    # every row again, from the files: the real frames in the run's camera, the fitted colour rule, model.pt
    K, size = np.asarray(summary["camera"]["K"]), tuple(summary["camera"]["size"])
    frames, covered = real_in_camera(read_real(real), K, size)
    assert all(np.array_equal(f.rgb, to_camera(r, K, size).rgb) for f, r in zip(frames, read_real(real), strict=True))
    assert all(c.mean() > 0.5 for c in covered) and any(c.mean() < 1 for c in covered)  # cameras differ
    info = summary["datasets"][name]
    colour = ColourBaseline.of(info["colour_baseline"])
    assert info["colour_baseline"]["held_out"] and info["val_frames"] == 1 and info["train_frames"] == 5
    assert summary["results"][f"colour: {name}"] == json.loads(
        json.dumps(score_masks(frames, [colour.predict(f.rgb) & c for f, c in zip(frames, covered, strict=True)]))
    )
    model = load_mask_model(out / name / "model.pt")
    masks = [(p >= 0.5) & c for p, c in zip(predict_masks(model.model, frames, "cpu"), covered, strict=True)]
    assert 0 < summary["results"][f"model: {name}"]["mean"]["recall"] < 1
    assert summary["results"][f"model: {name}"] == json.loads(json.dumps(score_masks(frames, masks)))
    # the checkpoint kept is the held-out best (the first on a tie)
    validation = info["validation"]
    assert [v["step"] for v in validation] == [1, 2, 3] and all("model_iou" in v for v in validation)
    assert info["selected_step"] == max(validation, key=lambda v: (v["model_iou"], -v["step"]))["step"]
    assert (out / "report.html").read_text().count("data:image/png") == 3  # loss + 2 frames
    assert f"| **model: {name}** | **mean** |" in (out / "report.md").read_text()
    assert len(list((out / "errors").iterdir())) == 2 and (out / "loss.png").is_file()


@pytest.mark.slow
def test_eval_only_reproduces_the_training_run(trained, real, tmp_path, capsys):
    out, summary = trained
    model = next(out.glob("*/model.pt"))
    assert seg("--model", str(model), "--real", str(real), "--out", str(tmp_path / "eval"), "--device", "cpu") == 0
    again = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert again["results"] == summary["results"] and again["baselines"] == summary["baselines"]
    assert "boundary F (3 px)" in capsys.readouterr().out


@pytest.mark.slow
def test_compare_trains_one_network_per_dataset(dataset, real, tmp_path):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(dataset, other)
    args = [
        "--compare",
        str(dataset),
        str(other),
        "--real",
        str(real),
        "--out",
        str(tmp_path / "run"),
        "--size",
        "96x72",
    ]
    assert seg(*args, "--steps", "1", "--batch", "2", "--device", "cpu") == 0
    summary = json.loads((tmp_path / "run" / "results.json").read_text())
    rows = ["background", *(f"{kind}: {n}" for n in (dataset.name, "other") for kind in ("colour", "model"))]
    assert list(summary["results"]) == rows
    # same frames, seed and budget: the same rule and network, scored on the same pixels
    for kind in ("colour", "model"):
        assert summary["results"][f"{kind}: {dataset.name}"] == summary["results"][f"{kind}: other"]


@pytest.mark.slow
def test_training_resumes_to_the_same_checkpoint(dataset, tmp_path):
    import torch

    from generator.benchmark.config import MaskTrainConfig
    from generator.benchmark.frames import BenchmarkInputError
    from generator.benchmark.mask_training import MaskData, train_masks
    from generator.benchmark.segmentation import read_mask_dataset

    data = MaskData.of(read_mask_dataset(dataset), val_frames=1)
    config = MaskTrainConfig(steps=4, batch=2, checkpoint_every=2, crop=(64, 48), width=4)
    straight = train_masks(data, config, tmp_path / "a", torch.device("cpu"))

    def stop_at_3(step, loss):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_masks(data, config, tmp_path / "b", torch.device("cpu"), on_step=stop_at_3)
    resumed = train_masks(data, config, tmp_path / "b", torch.device("cpu"))
    assert resumed.losses == straight.losses and resumed.validation == straight.validation and len(resumed.losses) == 4
    a, b = (torch.load(p / "checkpoint.pt", weights_only=False) for p in (tmp_path / "a", tmp_path / "b"))
    assert a["losses"] == b["losses"] and a["validation"] == b["validation"]
    for weights in ("model", "best"):
        wa, wb = (c[weights] if weights == "model" else c[weights]["model"] for c in (a, b))
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa), weights
    for k, v in straight.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k
    with pytest.raises(BenchmarkInputError, match="steps=4 there, 5 here"):
        train_masks(data, replace(config, steps=5), tmp_path / "b", torch.device("cpu"))
