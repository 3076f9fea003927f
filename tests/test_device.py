"""`render.device: gpu` (`--device gpu`): Cycles on OptiX/CUDA/HIP/oneAPI and Mitsuba on cuda when
present, else the CPU with a clear warning. CI has no GPU, so the fallback path is what runs here."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from conftest import decode, tiny_recipe

from generator.dataset.reader import read_samples


def _run(tmp_path, device):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        samples=1,
        views_per_scene=1,
        render={"width": 48, "height": 36, "samples": 2, "device": device},
        outputs=["transparent", "mask_obj", "depth"],
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = run(recipe, tmp_path / device)
    assert summary.failed == 0, summary.failures
    return decode(next(iter(read_samples(tmp_path / device)))), [str(w.message) for w in caught]


@pytest.mark.render
def test_gpu_device_renders_or_falls_back_with_a_warning(tmp_path):
    gpu, messages = _run(tmp_path, "gpu")
    used = gpu["meta"]["render"]["device_used"]
    assert gpu["meta"]["render"]["device"] == "gpu"
    if used == "cpu":  # no GPU here: the same CPU render as device cpu, and a warning saying so
        assert any("no GPU device found for Cycles; rendering on the CPU" in m for m in messages), messages
        cpu, _ = _run(tmp_path, "cpu")
        assert cpu["meta"]["render"]["device_used"] == "cpu"
        np.testing.assert_array_equal(gpu["mask_obj"], cpu["mask_obj"])
        np.testing.assert_array_equal(gpu["depth"], cpu["depth"])
    else:
        assert used in ("optix", "cuda", "hip", "oneapi", "metal")


def test_mitsuba_variant_follows_the_device():
    from generator.render.mitsuba.stokes import choose_variant, variant_candidates

    assert variant_candidates(False, "gpu")[0].startswith("cuda")
    assert not any(v.startswith("cuda") for v in variant_candidates(False, "cpu"))
    chosen = choose_variant(False, "gpu")  # cuda when a GPU driver loads, else llvm / scalar
    assert chosen.endswith("mono_polarized") and chosen.split("_")[0] in ("cuda", "llvm", "scalar")
    assert chosen == choose_variant(False, "cpu") or chosen.startswith("cuda")


@pytest.mark.render
def test_cli_device_flag_overrides_the_recipe(tmp_path):
    import yaml

    from generator.cli import main

    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        yaml.safe_dump(
            {
                "name": "dev",
                "samples": 1,
                "render": {"width": 32, "height": 24, "samples": 1},
                "outputs": ["transparent"],
            }
        )
    )
    assert main(["run", str(recipe), "--out", str(tmp_path / "o"), "--device", "gpu"]) == 0
    meta = json.loads(next(iter(read_samples(tmp_path / "o")))["meta.json"])
    assert meta["render"]["device"] == "gpu" and meta["render"]["device_used"] in (
        "cpu",
        "optix",
        "cuda",
        "hip",
        "oneapi",
    )
    with pytest.raises(SystemExit) as err:  # argparse: invalid choice, exit 2, nothing rendered
        main(["run", str(recipe), "--out", str(tmp_path / "o2"), "--device", "tpu"])
    assert err.value.code == 2 and not (tmp_path / "o2").exists()
