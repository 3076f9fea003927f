"""The depth-completion networks as a user gets them: the gated network's contract (starts as hole
filling, leaves the sensor alone where its gate is shut), model files saved and refused, the eval-only
benchmark, `opacify complete` on ClearGrasp-layout and plain rgb/depth folders (resampling checked
against completing the same frame at the network's own size), and the shipped checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_benchmark import dc_recipe, write_cleargrasp

from generator.benchmark.augment import camera_look, sensor_dropout
from generator.benchmark.config import SHIPPED_MODEL
from generator.benchmark.frames import Frame, fill_holes, network_inputs, to_camera
from generator.benchmark.real import read_real
from generator.benchmark.synthetic import read_dataset
from generator.cli.app import main

torch = pytest.importorskip("torch", reason="the networks need the train extra (PyTorch)")

from generator.benchmark.checkpoint import load_model, save_model  # noqa: E402
from generator.benchmark.model import DepthUNet, GatedDepthNet, loss_fn  # noqa: E402
from generator.benchmark.training import _better, predict  # noqa: E402


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    from synthetic import write_dataset

    return read_dataset(write_dataset(dc_recipe(), tmp_path_factory.mktemp("dc")))


def _eval_only(model: Path, real: Path, out: Path) -> int:
    """`opacify benchmark depth-completion --model MODEL`: scored on `real`, nothing trained."""
    return main(
        [
            "benchmark",
            "depth-completion",
            "--model",
            str(model),
            "--real",
            str(real),
            "--out",
            str(out),
            "--device",
            "cpu",
        ]
    )


def _trained_gated(width=4, seed=0) -> GatedDepthNet:
    """A gated network with random (not zero) heads, so its output differs from hole filling."""
    torch.manual_seed(seed)
    net = GatedDepthNet(width)
    torch.nn.init.normal_(net.gate.weight, std=0.5)
    torch.nn.init.normal_(net.correction.weight, std=0.5)
    torch.nn.init.constant_(net.gate.bias, 1.0)
    torch.nn.init.constant_(net.correction.bias, 0.3)
    return net.eval()


def _model_file(tmp_path, frames, net=None, name="m") -> Path:
    net = net or _trained_gated()
    return save_model(
        tmp_path / f"{name}.pt",
        net,
        net.body.down[0][0].out_channels,
        frames[0].K,
        frames[0].size,
        {"name": name, "samples": len(frames)},
    )


@pytest.mark.slow
def test_gated_network_starts_as_hole_filling_and_its_shut_gate_keeps_the_sensor(frames):
    x = torch.from_numpy(np.stack([network_inputs(f) for f in frames]))
    net = GatedDepthNet(4).eval()
    with torch.no_grad():
        assert torch.allclose(net(x), x[:, 3], atol=1e-6)
        net = _trained_gated()
        torch.nn.init.constant_(net.gate.bias, -30.0)  # the gate shut everywhere
        assert torch.allclose(net(x), x[:, 3], atol=1e-5)
        filled, logit, correction = net.heads(x)
        torch.nn.init.constant_(net.gate.bias, 30.0)  # open everywhere: filled + correction
        assert torch.allclose(net(x), filled + correction, atol=1e-5)
    gt = torch.from_numpy(np.stack([f.gt for f in frames]))
    tr = torch.from_numpy(np.stack([f.mask_tr for f in frames]))
    for model in (net.train(), DepthUNet(4).train()):
        loss = loss_fn(model, x, gt, tr, tr_weight=4.0)
        loss.backward()
        assert torch.isfinite(loss) and loss > 0


def test_sensor_dropout_adds_holes_off_the_glass_only(frames):
    f = frames[0]
    rng = np.random.default_rng(3)
    raw = sensor_dropout(f.raw, f.rgb, f.gt, f.mask_tr, f.K, rng)
    off = ~f.mask_tr
    assert np.array_equal(raw[f.mask_tr], f.raw[f.mask_tr])  # the glass' returns are the sensor model's
    assert ((raw == 0) & off).sum() > ((f.raw == 0) & off).sum()
    assert np.all((raw == f.raw) | (raw == 0))  # only holes, no new values
    again = sensor_dropout(f.raw, f.rgb, f.gt, f.mask_tr, f.K, np.random.default_rng(3))
    assert np.array_equal(raw, again)
    look = camera_look(f.rgb, np.random.default_rng(1))
    assert look.shape == f.rgb.shape and look.dtype == np.uint8 and not np.array_equal(look, f.rgb)


def test_held_out_selection_prefers_whole_image_safety_then_glass():
    ok = {"model_tr_rmse": 0.05, "model_all_rmse": 0.020, "filled_all_rmse": 0.020}
    better_glass_but_harmful = {"model_tr_rmse": 0.03, "model_all_rmse": 0.030, "filled_all_rmse": 0.020}
    better_glass = {"model_tr_rmse": 0.04, "model_all_rmse": 0.0205, "filled_all_rmse": 0.020}
    assert _better(ok, None)
    assert not _better(better_glass_but_harmful, ok)
    assert _better(better_glass, ok) and not _better(ok, better_glass)
    assert _better(ok, better_glass_but_harmful)


def test_model_file_round_trip_and_refusals(frames, tmp_path, capsys):
    path = _model_file(tmp_path, frames)
    loaded = load_model(path)
    x = torch.from_numpy(network_inputs(frames[0]))[None]
    with torch.no_grad():
        assert torch.equal(loaded.model(x), _trained_gated()(x))
    assert loaded.size == frames[0].size and np.allclose(loaded.K, frames[0].K) and loaded.name == "m"
    real = write_cleargrasp(tmp_path / "real", frames[:1])

    def refused(model: Path, match: str):
        code = _eval_only(model, real, tmp_path / "run")
        captured = capsys.readouterr()
        err = captured.out + captured.err
        assert code == 2 and str(model) in " ".join(err.split()) and match in " ".join(err.split()), err

    other = save_model(tmp_path / "wide.pt", GatedDepthNet(8), 4, frames[0].K, frames[0].size, {})  # says 4, is 8
    refused(other, "do not fit the gated network of width 4")
    residual = save_model(tmp_path / "res.pt", DepthUNet(4), 4, frames[0].K, frames[0].size, {})
    state = torch.load(residual, weights_only=True)
    state["architecture"] = "gated"
    torch.save(state, tmp_path / "mislabelled.pt")
    refused(tmp_path / "mislabelled.pt", "do not fit the gated network")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:3000])
    refused(tmp_path / "cut.pt", "not a readable model file")
    torch.save({"identity": {}, "model": {}}, tmp_path / "checkpoint.pt")
    refused(tmp_path / "checkpoint.pt", "not an Opacify depth-completion model")
    state = torch.load(path, weights_only=True)
    state["state_dict"]["gate.weight"][:] = float("nan")
    torch.save(state, tmp_path / "nan.pt")
    refused(tmp_path / "nan.pt", "not finite")
    refused(tmp_path / "absent.pt", "no such file")


def test_eval_only_scores_a_model_file_without_training(frames, tmp_path):
    path = _model_file(tmp_path, frames)
    real = write_cleargrasp(tmp_path / "real", frames[:2])
    out = tmp_path / "run"
    assert _eval_only(path, real, out) == 0
    summary = json.loads((out / "results.json").read_text())
    assert list(summary["results"]) == ["raw", "filled", "model: m"]
    assert not (out / "checkpoint.pt").exists() and not (out / "m").exists()  # nothing trained
    model = load_model(path)
    cams = [to_camera(f, model.K, model.size) for f in read_real(real)]
    from generator.benchmark.scoring import score

    expected = score(cams, predict(model.model, cams, "cpu"))
    assert summary["results"]["model: m"] == json.loads(json.dumps(expected))


def _write_plain(folder: Path, frames: list[Frame], scale: int = 1, intrinsics: bool = True) -> Path:
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    for i, f in enumerate(frames):
        size = (f.size[0] * scale, f.size[1] * scale)
        rgb = cv2.resize(f.rgb, size, interpolation=cv2.INTER_NEAREST)
        raw = cv2.resize(f.raw, size, interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(folder / "rgb" / f"f{i}.png"), rgb[..., ::-1])
        cv2.imwrite(str(folder / "depth" / f"f{i}.png"), np.rint(raw * 1000).astype(np.uint16))
    if intrinsics:
        K = frames[0].K
        (folder / "intrinsics.json").write_text(
            json.dumps(
                {
                    "fx": K[0, 0],
                    "fy": K[1, 1],
                    "cx": K[0, 2],
                    "cy": K[1, 2],
                    "width": frames[0].size[0],
                    "height": frames[0].size[1],
                }
            )
        )
    return folder


def test_complete_writes_depth_in_the_frames_own_camera(frames, tmp_path, capsys):
    """At the network's own size the output is the network's prediction; at twice the size (same
    camera, pixels doubled) it is the same depth seen at twice the resolution."""
    path = _model_file(tmp_path, frames)
    model = load_model(path)
    one = _write_plain(tmp_path / "one", frames[:2])
    two = _write_plain(tmp_path / "two", frames[:2], scale=2)
    assert main(["complete", "--model", str(path), str(one), str(tmp_path / "out1")]) == 0
    assert main(["complete", "--model", str(path), str(two), str(tmp_path / "out2"), "--format", "both"]) == 0
    for i, f in enumerate(frames[:2]):
        mm = np.rint(f.raw * 1000) / 1000  # what the PNG held
        frame = Frame(f.name, f.rgb, mm.astype(np.float32), f.gt, f.mask_tr, K=f.K)
        expected = predict(model.model, [frame], "cpu")[0]
        got = cv2.imread(str(tmp_path / "out1" / f"f{i}.png"), cv2.IMREAD_UNCHANGED)
        assert got.dtype == np.uint16 and got.shape == f.raw.shape
        assert np.abs(got / 1000.0 - expected).max() <= 0.0006
        assert np.abs(expected - fill_holes(frame.raw)).max() > 0.005  # the network changed something
        big = cv2.imread(str(tmp_path / "out2" / f"f{i}.png"), cv2.IMREAD_UNCHANGED)
        assert big.shape == (2 * f.raw.shape[0], 2 * f.raw.shape[1])
        from generator.image_codecs import read_exr

        assert np.allclose(read_exr(tmp_path / "out2" / f"f{i}.exr")["Z"] * 1000, big, atol=0.51)
        change = big.astype(np.float64)[::2, ::2] - got  # same surfaces, twice the pixels
        assert np.median(np.abs(change)) <= 2  # mm
    listing = json.loads((tmp_path / "out2" / "completion.json").read_text())
    assert [Path(e["output"][0]).name for e in listing["frames"]] == ["f0.png", "f1.png"]
    # without intrinsics at another size: refused before anything is written, naming the file
    bare = _write_plain(tmp_path / "bare", frames[:1], scale=2, intrinsics=False)
    assert main(["complete", "--model", str(path), str(bare), str(tmp_path / "out3")]) == 2
    captured = capsys.readouterr()
    err = " ".join((captured.out + captured.err).split())
    assert "f0.png" in err and "without intrinsics" in err and not (tmp_path / "out3").exists()


def test_complete_reads_the_cleargrasp_layout(frames, tmp_path):
    path = _model_file(tmp_path, frames)
    real = write_cleargrasp(tmp_path / "real", frames[:2])
    assert main(["complete", "--model", str(path), str(real), str(tmp_path / "out")]) == 0
    written = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*.png"))
    assert written == ["cam0/000000000-completed-depth.png", "cam1/000000001-completed-depth.png"]
    for p, f in zip(written, frames[:2], strict=True):
        assert cv2.imread(str(tmp_path / "out" / p), cv2.IMREAD_UNCHANGED).shape == f.raw.shape


def _upsampled(f: Frame, n: int) -> Frame:
    """``f`` with every pixel repeated n x n times, and the K of those pixels (centres at n*x + (n-1)/2)."""
    size = (n * f.size[0], n * f.size[1])

    def up(a):
        return cv2.resize(a, size, interpolation=cv2.INTER_NEAREST)

    K = f.K * np.array([[n, 1, n], [1, n, n], [1, 1, 1]])
    K[:2, 2] += (n - 1) / 2
    return Frame(f.name, up(f.rgb), up(f.raw), up(f.gt), up(f.mask_tr.astype(np.uint8)) > 0, K=K)


@pytest.mark.slow
def test_the_shipped_checkpoint_completes_a_real_layout_frame(frames, tmp_path):
    """The shipped network on a ClearGrasp-layout frame at 4x its size: eval-only and complete run, and
    away from the glass, where the raw depth is valid, it keeps the sensor's depth."""
    shipped = load_model(SHIPPED_MODEL)
    assert shipped.architecture == "gated" and SHIPPED_MODEL.stat().st_size <= 20 * 2**20
    assert {"recipe", "samples", "seed", "command"} <= set(shipped.provenance)
    real = write_cleargrasp(tmp_path / "real", [_upsampled(f, 4) for f in frames[:2]], K_scale=1.0)
    out = tmp_path / "eval"
    assert _eval_only(SHIPPED_MODEL, real, out) == 0
    assert "model: depth_completion" in json.loads((out / "results.json").read_text())["results"]
    assert main(["complete", str(real), str(tmp_path / "done")]) == 0  # --model defaults to the shipped one
    for f, png in zip(frames[:2], sorted((tmp_path / "done").rglob("*.png")), strict=True):
        got = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
        big = _upsampled(f, 4)
        raw = big.raw
        far = (cv2.distanceTransform((~big.mask_tr).astype(np.uint8), cv2.DIST_L2, 5) > 16) & (raw > 0)
        assert got.shape == raw.shape and far.sum() > 2000
        change = np.abs(got[far] - raw[far])  # on the real frames: 96-99.9 % within 5 mm (docs/benchmark.md)
        assert np.median(change) <= 0.001 and np.mean(change <= 0.005) >= 0.8


@pytest.mark.slow
def test_complete_reads_the_transcg_layout(frames, tmp_path):
    """An `opacify export --format transcg` folder: every view's depth1 completed beside its name, the
    same depth as completing the frame TransCG's reader gives (the view's own K)."""
    from synthetic import write_dataset
    from test_benchmark import export_transcg

    dataset = write_dataset(dc_recipe(), tmp_path / "dc")
    export_transcg(dataset, tmp_path / "transcg")
    path = _model_file(tmp_path, frames)
    assert main(["complete", "--model", str(path), str(tmp_path / "transcg"), str(tmp_path / "out")]) == 0
    model = load_model(path)
    from generator.benchmark.complete import complete_frame

    views = read_real(tmp_path / "transcg", "train")
    assert len(views) == len(frames)
    for view in views:
        scene, number, _ = view.name.split("/")
        got = cv2.imread(str(tmp_path / "out" / scene / number / "depth1-completed.png"), cv2.IMREAD_UNCHANGED)
        expected = complete_frame(model.model, view, model.K, model.size, "cpu")
        assert got.shape == view.raw.shape and np.abs(got / 1000.0 - expected).max() <= 0.0006
