"""generator.train.decoders.opacify_handler with the stock webdataset library: every member of every
shard read through `wds.WebDataset(url).decode(opacify_handler, spec)` equals what
generator.train.loader.iter_samples gives (dtype and values), on synthetic data with every optional
member the z-buffer can make, and (render tier) on the rendered tiny dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import webdataset as wds
from conftest import render_fixture, tiny_recipe

from generator.dataset.manifest import read_manifest
from generator.image_codecs import encode_png, read_exr_bytes
from generator.train.decoders import MODALITIES, is_16bit_png, opacify_handler
from generator.train.loader import iter_samples

EVERY_OUTPUT = ["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "depth_raw", "plane_distance"]
RGB_MEMBERS = {"transparent.png", "opaque.png", "augmented.png"}


@pytest.fixture(scope="module")
def every_member(tmp_path_factory):
    """A synthetic dataset with depth_raw, plane_distance, per-object EXRs and linear EXRs too."""
    from synthetic import write_dataset

    recipe = tiny_recipe(outputs=[*EVERY_OUTPUT, "per_object"], render={"linear_exr": True})
    root = write_dataset(recipe, tmp_path_factory.mktemp("every_member"))
    return recipe, root, None


@render_fixture(scope="module")
def rendered_depth_raw(tmp_path_factory):
    """A real render with simulated raw depth (uint16 mm) and plane distance, at 64x48."""
    from generator.run.pipeline import run

    recipe = tiny_recipe(outputs=EVERY_OUTPUT, samples=2, render={"width": 64, "height": 48, "samples": 1})
    out = tmp_path_factory.mktemp("rendered_depth_raw")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return recipe, out, None


def _stock(url: str, *handlers) -> dict:
    """{key: decoded sample} through the stock webdataset decoder."""
    ds = wds.WebDataset(url, shardshuffle=False, empty_check=False).decode(*handlers)
    return {s["__key__"]: s for s in ds}


def _members(sample: dict) -> list[str]:
    return sorted(k for k in sample if not k.startswith("__"))


def _assert_same(member: str, got, expect) -> None:
    if isinstance(expect, dict):  # meta.json, or an EXR of no known layout (channels by name)
        assert isinstance(got, dict) and sorted(got) == sorted(expect), member
        for k, v in expect.items():
            if isinstance(v, np.ndarray):
                assert got[k].dtype == v.dtype, (member, k)
                np.testing.assert_array_equal(got[k], v, err_msg=f"{member} {k}")
            else:
                assert got[k] == v, (member, k)
        return
    assert isinstance(got, np.ndarray), (member, type(got))
    assert (got.dtype, got.shape) == (expect.dtype, expect.shape), member
    np.testing.assert_array_equal(got, expect, err_msg=member)


def _reference(root: Path, members: list[str]) -> dict:
    """{key: {member: array}} from the project's own loader (and, for EXRs it has no modality for,
    the channel dict of generator.image_codecs)."""
    modalities = [m for m, (member, _) in MODALITIES.items() if member in members]
    out = {}
    for s in iter_samples(root, modalities):
        out[s["__key__"]] = {MODALITIES[m][0]: s[m] for m in modalities}
    return out


def _check_dataset(root: Path) -> int:
    manifest = read_manifest(root)
    members = manifest["members"]
    reference = _reference(root, members)
    compared = 0
    for shard in manifest["shards"]:
        url = str(root / shard["path"])
        raw = _stock(url)
        for spec in ("rgb8", "l8", "pil"):
            decoded = _stock(url, opacify_handler, spec)
            assert sorted(decoded) == sorted(shard["keys"])
            for key, sample in decoded.items():
                assert _members(sample) == members, key
                for member in members:
                    got = sample[member]
                    if member in reference[key]:
                        expect = reference[key][member]
                    else:  # per_object_*.exr: no loader modality; the channels by name
                        expect = read_exr_bytes(raw[key][member])
                    if member in RGB_MEMBERS and spec != "rgb8":
                        continue  # colour images are the stock spec's business ("l8" greys, "pil" PIL images)
                    _assert_same(member, got, expect)
                    compared += 1
    return compared


def test_every_member_decodes_as_the_loader_does(every_member):
    """Fast tier: every member (uint16 depth_raw and mask_obj, every EXR layout, RGB, meta) of every
    shard equals iter_samples' arrays, whichever stock image spec follows the handler."""
    _, root, _ = every_member
    members = read_manifest(root)["members"]
    assert {"depth_raw.png", "mask_obj.png", "per_object_depth.exr", "transparent.exr"} <= set(members)
    assert _check_dataset(root) > 0


def test_rendered_members_decode_as_the_loader_does(tiny_dataset):
    """The same on the tiny dataset (synthetic, and the real render in the render tier)."""
    _, root, _ = tiny_dataset
    assert _check_dataset(root) > 0


def test_rendered_depth_raw_decodes_as_the_loader_does(rendered_depth_raw):
    """Render tier: the real renderer's depth_raw.png (uint16 mm, above 255) and EXRs, intact."""
    _, root, _ = rendered_depth_raw
    url = str(root / read_manifest(root)["shards"][0]["path"])
    sample = next(iter(_stock(url, opacify_handler, "rgb8").values()))
    assert sample["depth_raw.png"].dtype == np.uint16 and sample["depth_raw.png"].max() > 255
    assert _check_dataset(root) > 0


def test_stock_decoding_alone_is_lossy_and_the_handler_is_not(every_member):
    """Why the handler exists: "rgb8" alone clips uint16 millimetres to 255 and leaves EXRs as bytes."""
    _, root, _ = every_member
    url = str(root / read_manifest(root)["shards"][0]["path"])
    stock = next(iter(_stock(url, "l8").values()))
    ours = next(iter(_stock(url, opacify_handler, "l8").values()))
    assert ours["depth_raw.png"].dtype == np.uint16 and ours["depth_raw.png"].max() > 255
    assert stock["depth_raw.png"].max() <= 255  # what a user of the stock decoders alone gets
    assert isinstance(stock["depth.exr"], bytes)
    assert ours["depth.exr"].dtype == np.float32 and ours["normal.exr"].shape[-1] == 3


def test_handler_takes_only_its_members():
    """None for colour PNGs, JSON and unknown extensions (the stock handlers decode them); any 16-bit
    PNG is decoded as stored whatever its name."""
    rgb = encode_png(np.zeros((4, 5, 3), np.uint8))
    deep = np.arange(20, dtype=np.uint16).reshape(4, 5) * 1000
    assert opacify_handler(".transparent.png", rgb) is None
    assert opacify_handler(".meta.json", b"{}") is None
    assert opacify_handler(".notes.txt", b"x") is None
    assert not is_16bit_png(rgb) and is_16bit_png(encode_png(deep))
    out = opacify_handler(".extra_depth.png", encode_png(deep))
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, deep)
    mask = opacify_handler(".mask_tr.png", encode_png(np.eye(4, dtype=np.uint8)))
    assert mask.dtype == np.uint8 and mask.shape == (4, 4)
