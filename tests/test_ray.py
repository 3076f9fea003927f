"""The Ray backend renders the same dataset as the process backend, sample for sample."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import abort_env

from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify
from generator.image_codecs import decode_png, read_exr_bytes
from generator.recipe import recipe_from_dict
from generator.run.pipeline import run

RECIPE = {
    "name": "ray",
    "seed": 11,
    "samples": 4,
    "samples_per_shard": 1,
    "render": {"width": 48, "height": 36, "samples": 4},
    "transparent": {"count": [1, 2]},
    "distractors": {"count": [0, 1]},
}
VOLATILE_META = ("timings", "versions")


@pytest.mark.slow
def test_import_generator_does_not_import_ray():
    code = (
        "import sys, generator, generator.run.pipeline, generator.dataset.shards, generator.cli; "
        "assert 'ray' not in sys.modules, 'ray imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def comparable(sample: dict) -> tuple[dict, dict]:
    meta = json.loads(sample["meta.json"])
    for k in VOLATILE_META:
        meta.pop(k)
    pixels = {k: v for k, v in sample.items() if not k.startswith("__") and k != "meta.json"}
    return meta, pixels


@pytest.mark.render
def test_ray_backend_equals_process_backend(tmp_path):
    ray = pytest.importorskip("ray")
    recipe = recipe_from_dict(RECIPE)
    proc_out, ray_out = tmp_path / "process", tmp_path / "ray"
    assert run(recipe, proc_out, workers=2).failed == 0

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:  # the actors publish to an fsspec URL and recycle their renderer after every sample
        events = []
        summary = run(
            recipe,
            f"file://{ray_out}",
            workers=2,
            backend="ray",
            progress=events.append,
            staging=tmp_path / "staging",
            recycle_after=1,
            ray_options={"num_cpus_per_worker": 1},
        )
    finally:
        ray.shutdown()
    assert not list((tmp_path / "staging").glob("shards/*.tar"))  # published, then removed locally
    assert summary.failed == 0 and summary.rendered == 4
    assert verify(ray_out) == []
    assert len({e["name"] for e in events if e["event"] == "shard"}) == 4

    a, b = list(read_samples(proc_out)), list(read_samples(ray_out))
    assert [s["__key__"] for s in a] == [s["__key__"] for s in b] == [f"s{i:07d}_v000" for i in range(4)]
    identical = 0
    for sa, sb in zip(a, b, strict=True):
        (meta_a, px_a), (meta_b, px_b) = comparable(sa), comparable(sb)
        assert meta_a == meta_b  # scene descriptions, K, poses, seeds, render settings
        assert sorted(px_a) == sorted(px_b)
        for name in px_a:
            if px_a[name] == px_b[name]:
                identical += 1
                continue
            if name.endswith(".png"):
                x, y = decode_png(px_a[name]).astype(float), decode_png(px_b[name]).astype(float)
                assert np.abs(x - y).max() <= 1, name
            else:
                for ch, arr in read_exr_bytes(px_a[name]).items():
                    np.testing.assert_allclose(arr, read_exr_bytes(px_b[name])[ch], atol=1e-5, err_msg=name)
    total = sum(len(comparable(s)[1]) for s in a)
    print(f"bit-identical members: {identical} of {total}")
    assert identical == total, "Cycles with the same seed and thread count should be bit-identical"
    # same shard bytes except meta.json timings: compare the manifests' keys / counts
    ma, mb = read_manifest(proc_out), read_manifest(ray_out)
    assert [(s["name"], s["keys"]) for s in ma["shards"]] == [(s["name"], s["keys"]) for s in mb["shards"]]


@pytest.mark.render
def test_ray_actor_death_is_survived(tmp_path, monkeypatch):
    """An actor that aborts (the Blender-crash hook) is replaced; its sample is charged one attempt
    per crash and ends as failed; every other sample is rendered."""
    ray = pytest.importorskip("ray")
    recipe = recipe_from_dict({**RECIPE, "samples": 3, "retries": 1})
    for name, value in abort_env("s0000001_v000").items():  # inherited by the local Ray cluster's actors
        monkeypatch.setenv(name, value)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        events = []
        summary = run(recipe, tmp_path, workers=2, backend="ray", progress=events.append)
    finally:
        ray.shutdown()
    assert summary.failed == 1 and summary.rendered == 2
    [failure] = read_manifest(tmp_path)["failures"]
    assert failure["key"] == "s0000001_v000" and failure["attempts"] == 2 and failure["seed"] == recipe.seed
    assert sum(e["event"] == "workers_lost" for e in events) == 2
    assert [s["__key__"] for s in read_samples(tmp_path)] == ["s0000000_v000", "s0000002_v000"]
    assert verify(tmp_path) == []


def test_ray_flags_need_the_ray_backend(tmp_path, capsys):
    from generator.cli import main

    recipe = tmp_path / "r.yaml"
    recipe.write_text(json.dumps(RECIPE))
    assert main(["run", str(recipe), "--out", str(tmp_path / "o"), "--address", "auto"]) == 2
    assert main(["run", str(recipe), "--out", str(tmp_path / "o"), "--num-gpus-per-worker", "1"]) == 2
    assert not (tmp_path / "o").exists()
