"""generator.train.loader: streaming loaders over shards (synthetic, and rendered in the render tier); the
ControlNet export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from generator.dataset.manifest import read_manifest
from generator.image_codecs import exr_bytes
from generator.train import loader as data

EXPECTED = {  # modality -> (dtype, shape for an H x W render)
    "transparent": (np.uint8, lambda h, w: (h, w, 3)),
    "opaque": (np.uint8, lambda h, w: (h, w, 3)),
    "mask_obj": (np.uint16, lambda h, w: (h, w)),
    "mask_tr": (np.uint8, lambda h, w: (h, w)),
    "depth": (np.float32, lambda h, w: (h, w)),
    "normal": (np.float32, lambda h, w: (h, w, 3)),
}


def test_every_modality_reads_back(tiny_dataset):
    recipe, folder, decoded = tiny_dataset
    members = read_manifest(folder)["members"]
    present = [m for m, (member, _) in data.MODALITIES.items() if member in members]
    assert set(EXPECTED) | {"meta"} <= set(present)
    h, w = recipe.render.height, recipe.render.width
    by_key = {s["__key__"]: s for s in decoded}
    samples = list(data.iter_samples(folder, present))
    assert [s["__key__"] for s in samples] == [k for shard in read_manifest(folder)["shards"] for k in shard["keys"]]
    for s in samples:
        ref = by_key[s["__key__"]]
        assert isinstance(s["meta"], dict) and s["meta"]["key"] == s["__key__"]
        for m, (dtype, shape) in EXPECTED.items():
            assert s[m].dtype == dtype and s[m].shape == shape(h, w), m
            np.testing.assert_array_equal(s[m], ref[m])  # same values as the reference decoder
        assert s["mask_obj"].max() > 0 and set(np.unique(s["mask_tr"])) <= {0, 1}
        assert (s["depth"] > 0).any() and np.isfinite(s["depth"]).all()


def test_modality_choice_and_errors(synthetic):
    _, folder, _ = synthetic
    s = next(data.iter_samples(folder, ["depth"]))
    assert set(s) == {"__key__", "__url__", "depth"}
    with pytest.raises(ValueError, match="unknown modalities"):
        data.iter_samples(folder, ["nope"])
    with pytest.raises(KeyError, match="stokes"):  # asked for a member this dataset does not have
        data.iter_samples(folder, ["stokes"])


def test_shard_shuffle_is_seeded(synthetic):
    _, folder, _ = synthetic
    urls = [f"u{i}" for i in range(20)]
    assert data.order_shards(urls, False, 0) == urls
    a, b = data.order_shards(urls, True, 3), data.order_shards(urls, True, 3)
    assert a == b and sorted(a) == sorted(urls) and a != urls
    assert data.order_shards(urls, True, 3, epoch=1) != a

    def keys(**kw):
        return [s["__key__"] for s in data.iter_samples(folder, ["meta"], **kw)]

    plain = keys()
    orders = {tuple(keys(shuffle_shards=True, seed=seed)) for seed in range(8)}
    assert all(sorted(o) == sorted(plain) for o in orders) and len(orders) > 1  # 2 shards: both orders occur
    assert keys(shuffle_shards=True, seed=5) == keys(shuffle_shards=True, seed=5)
    assert sorted(keys(shuffle_buffer=4, seed=1)) == sorted(plain)


def test_exr_decoding_of_polarization_members():
    """Channel stacking of the Stokes-family members (the tiny datasets have none; real Stokes renders
    are read back by the same code in test_polarization's datasets)."""
    h, w = 4, 5
    s = {f"S{i}": np.full((h, w), i, np.float32) for i in range(4)}
    out = data.decode_member("stokes.exr", exr_bytes(s))
    assert out.dtype == np.float32 and out.shape == (h, w, 4) and (out[..., 2] == 2).all()
    colour = {f"S{i}.{c}": np.full((h, w), 10 * i + j, np.float32) for i in range(4) for j, c in enumerate("RGB")}
    out = data.decode_member("stokes.exr", exr_bytes(colour))
    assert out.shape == (h, w, 4, 3) and out[0, 0, 3, 1] == 31
    assert data.decode_member("dolp.exr", exr_bytes({"DoLP": np.zeros((h, w), np.float32)})).shape == (h, w)


def test_torch_iterable_dataset(tiny_dataset):
    import torch

    recipe, folder, decoded = tiny_dataset
    ds = data.OpacifyIterableDataset(folder, ["transparent", "mask_obj", "depth"], channels_first=True)
    assert isinstance(ds, torch.utils.data.IterableDataset)
    items = list(torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2))
    assert sorted(i["__key__"] for i in items) == sorted(s["__key__"] for s in decoded)  # each sample once
    first = items[0]
    h, w = recipe.render.height, recipe.render.width
    assert first["transparent"].shape == (3, h, w) and first["transparent"].dtype == torch.uint8
    assert first["mask_obj"].dtype == torch.int32 and first["depth"].dtype == torch.float32


# --------------------------------------------------------------------------- ControlNet export


def test_controlnet_export_layout(tiny_dataset, tmp_path):
    """The files against the documented layout (runs without the `datasets` library)."""
    from generator.export import EXPORTERS
    from generator.image_codecs import decode_png
    from generator.train.triplets import sample_triplets

    _, folder, decoded = tiny_dataset
    out = tmp_path / "cn"
    summary = EXPORTERS["controlnet"](folder, out, size=48)
    rows = [json.loads(line) for line in (out / "train" / "metadata.jsonl").read_text().splitlines()]
    expected = {(t.key, t.object_id): t for s in decoded for t in sample_triplets(s, size=48, min_pixels=16)}
    assert summary["triplets"] == len(rows) == len(expected) > 0
    for r in rows:
        assert r["file_name"].startswith("image/") and r["conditioning_image_file_name"].startswith("conditioning/")
        assert r["text"] == f"opcfy opaque metallic {r['category'].replace('_', ' ')}"
        t = expected[(r["key"], r["object_id"])]
        assert r["crop"] == [t.transform.left, t.transform.top, t.transform.side, 48]
        np.testing.assert_array_equal(decode_png((out / "train" / r["file_name"]).read_bytes()), t.target)
        np.testing.assert_array_equal(
            decode_png((out / "train" / r["conditioning_image_file_name"]).read_bytes()), t.masked_input
        )
        assert set(np.unique(decode_png((out / "train" / r["mask_file_name"]).read_bytes()))) <= {0, 255}


@pytest.mark.slow
def test_controlnet_export_loads_with_datasets(synthetic, tmp_path, monkeypatch):
    import datasets  # pinned in the test extra

    from generator.export import EXPORTERS
    from generator.train.triplets import sample_triplets

    _, folder, decoded = synthetic
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    out = tmp_path / "cn"
    summary = EXPORTERS["controlnet"](folder, out, size=64, prompt="{trigger} metal {category}", trigger="zq")
    expected = [(t.key, t.object_id) for s in decoded for t in sample_triplets(s, size=64, min_pixels=16)]
    assert summary["triplets"] == len(expected) > 0
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "cache"))["train"]
    assert {"image", "conditioning_image", "mask", "text"} <= set(ds.column_names)
    assert isinstance(ds.features["image"], datasets.Image) and isinstance(
        ds.features["conditioning_image"], datasets.Image
    )
    assert sorted(zip(ds["key"], ds["object_id"], strict=True)) == sorted(expected)
    by_key = {s["__key__"]: s for s in decoded}
    for row in ds:
        assert row["image"].size == row["conditioning_image"].size == row["mask"].size == (64, 64)
        assert row["text"] == f"zq metal {row['category'].replace('_', ' ')}"
        t = next(
            t for t in sample_triplets(by_key[row["key"]], size=64, min_pixels=16) if t.object_id == row["object_id"]
        )
        np.testing.assert_array_equal(np.asarray(row["image"]), t.target)  # image = Ī_op
        np.testing.assert_array_equal(np.asarray(row["conditioning_image"]), t.masked_input)  # = Ī_tr
        np.testing.assert_array_equal(np.asarray(row["mask"]) > 0, t.mask > 0)  # mask = M̄_tr
    with pytest.raises(FileExistsError):
        EXPORTERS["controlnet"](folder, out)
    meta = [json.loads(line) for line in (out / "train" / "metadata.jsonl").read_text().splitlines()]
    assert all((out / "train" / r["file_name"]).is_file() for r in meta)


def test_export_cli(synthetic, tmp_path):
    from generator.cli import main

    _, folder, _ = synthetic
    out = tmp_path / "cn"
    assert (
        main(
            [
                "export",
                str(folder),
                "--format",
                "controlnet",
                str(out),
                "--size",
                "32",
                "--mask-aug-strength",
                "1",
                "--seed",
                "2",
            ]
        )
        == 0
    )
    exported = json.loads((out / "export.json").read_text())
    assert exported["size"] == 32 and exported["augmentation"]["strength"] == 1
    assert main(["export", str(folder), "--format", "nope", str(tmp_path / "x")]) == 2
