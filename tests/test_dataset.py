"""Dataset folder: shard round trip through webdataset, reproducible tars, verify, shard plan, resume guard."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import webdataset as wds

from generator.dataset.layout import STATE, sha256_file
from generator.dataset.manifest import read_manifest, recipe_fingerprint, write_manifest
from generator.dataset.members import member_names
from generator.dataset.plan import select_shards, shard_plans
from generator.dataset.reader import read_samples
from generator.dataset.shards import tar_bytes, write_shard
from generator.dataset.staging import Staging
from generator.dataset.verify import verify
from generator.image_codecs import decode_png, encode_png, exr_bytes, read_exr_bytes
from generator.recipe import recipe_from_dict
from generator.run.output import DatasetExistsError, prepare_output
from generator.scene.assets import DatasetStore, NamingStore

OUTPUTS = ["transparent", "mask_obj", "depth"]
MEMBERS = ["depth.exr", "mask_obj.png", "meta.json", "transparent.png"]


def small_recipe(**extra):
    data = {
        "name": "t",
        "samples": 5,
        "samples_per_shard": 3,
        "outputs": OUTPUTS,
        "render": {"width": 16, "height": 12},
    }
    data.update(extra)
    return recipe_from_dict(data)


def fake_sample(i: int) -> dict:
    rng = np.random.default_rng(i)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    mask = rng.integers(0, 65536, (12, 16), dtype=np.uint16)
    mask[0, 0] = 65535  # the full 16-bit range must survive
    depth = rng.uniform(0, 5, (12, 16)).astype(np.float32)
    depth[mask < 1000] = 0
    return {
        "__key__": f"s{i:07d}_v000",
        "transparent.png": encode_png(rgb),
        "mask_obj.png": encode_png(mask),
        "depth.exr": exr_bytes({"Z": depth}),
        "meta.json": json.dumps({"index": i}).encode(),
        "_arrays": (rgb, mask, depth),
    }


def members(sample):
    """The WebDataset members (and __key__) of a fake sample, without its reference arrays."""
    return {k: v for k, v in sample.items() if k != "_arrays"}


def build_dataset(root, recipe=None, samples=None):
    """Stage and write every shard of the plan from fake samples, then the manifest."""
    recipe = recipe or small_recipe()
    plans = shard_plans(recipe)
    made = {}
    for plan in plans:
        staging = Staging(root, plan)
        keys = []
        for i in plan.indices:
            s = (samples or fake_sample)(i)
            made[s["__key__"]] = s
            m = members(s)
            key = m.pop("__key__")
            keys.append(key)
            staging.put(key, m)
            assert staging.done(key)
        write_shard(root, plan, staging.samples(keys), staging.failures(keys))
        staging.remove()
    manifest = write_manifest(root, recipe, plans)
    return recipe, plans, manifest, made


@pytest.fixture
def ds(tmp_path):
    recipe, plans, manifest, made = build_dataset(tmp_path)
    return tmp_path, recipe, plans, manifest, made


# ------------------------------------------------------------------------------------- round trip


def test_manifest_contents(ds):
    root, recipe, plans, manifest, made = ds
    assert manifest["members"] == MEMBERS
    assert manifest["samples"] == manifest["planned_samples"] == 5
    assert manifest["complete"] is True
    assert [s["name"] for s in manifest["shards"]] == ["train-000000.tar", "train-000001.tar"]
    assert [s["count"] for s in manifest["shards"]] == [3, 2]
    for s in manifest["shards"]:
        path = root / s["path"]
        assert path.is_file()
        assert s["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert s["bytes"] == path.stat().st_size
    assert read_manifest(root) == json.loads((root / "manifest.json").read_text())
    # no temporary files or staging left behind
    assert not list((root / "shards").glob(".*"))
    assert not (root / STATE / "staging").exists() or not any((root / STATE / "staging").rglob("*"))


def _check_samples(got, made):
    assert [s["__key__"] for s in got] == sorted(made)
    for s in got:
        ref = made[s["__key__"]]
        for name in MEMBERS:
            assert s[name] == ref[name], name
        assert set(k for k in s if not k.startswith("__")) == set(MEMBERS)
        rgb, mask, depth = ref["_arrays"]
        assert np.array_equal(decode_png(s["transparent.png"]), rgb)
        decoded_mask = decode_png(s["mask_obj.png"])
        assert decoded_mask.dtype == np.uint16
        assert np.array_equal(decoded_mask, mask)
        exr = read_exr_bytes(s["depth.exr"])
        assert exr["Z"].dtype == np.float32
        assert np.array_equal(exr["Z"], depth)
        assert json.loads(s["meta.json"]) == json.loads(ref["meta.json"])


def test_round_trip_with_webdataset(ds):
    root, _, _, manifest, made = ds
    urls = [str(root / s["path"]) for s in manifest["shards"]]
    got = list(wds.WebDataset(urls, shardshuffle=False))
    _check_samples(got, made)


def test_round_trip_with_read_samples(ds):
    root, _, _, _, made = ds
    _check_samples(list(read_samples(root)), made)


def test_tar_bytes_matches_written_shard(ds):
    root, _, plans, manifest, made = ds
    first = [members(made[k]) for k in manifest["shards"][0]["keys"]]
    assert tar_bytes(first) == (root / manifest["shards"][0]["path"]).read_bytes()


def test_png_uint16_and_uint8_roundtrip():
    a16 = (np.arange(20 * 10, dtype=np.uint32).reshape(10, 20) * 321 % 65536).astype(np.uint16)
    a8 = np.eye(5, dtype=np.uint8)
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[..., 0] = 255  # red stays red (RGB order, not BGR)
    assert np.array_equal(decode_png(encode_png(a16)), a16)
    assert np.array_equal(decode_png(encode_png(a8)), a8)
    assert np.array_equal(decode_png(encode_png(rgb)), rgb)


def test_tar_is_reproducible(tmp_path):
    digests = []
    for run in ("a", "b"):
        root = tmp_path / run
        _, _, manifest, _ = build_dataset(root)
        digests.append([s["sha256"] for s in manifest["shards"]])
        assert [sha256_file(root / s["path"]) for s in manifest["shards"]] == digests[-1]
    assert digests[0] == digests[1]


def test_different_content_different_digest(tmp_path):
    _, _, m1, _ = build_dataset(tmp_path / "a")
    _, _, m2, _ = build_dataset(
        tmp_path / "b", samples=lambda i: {**fake_sample(i + 100), "__key__": fake_sample(i)["__key__"]}
    )
    assert m1["shards"][0]["sha256"] != m2["shards"][0]["sha256"]


def test_staging_survives_interruption(tmp_path):
    plan = shard_plans(small_recipe())[0]
    staging = Staging(tmp_path, plan)
    (staging.dir / "s0000000_v000.tmp").mkdir(parents=True)  # a crashed put
    assert not staging.done("s0000000_v000")
    staging.put("s0000000_v000", {"meta.json": b"{}"})
    assert staging.done("s0000000_v000")
    staging.fail("s0000001_v000", {"key": "s0000001_v000", "error": "boom"})
    assert staging.done("s0000001_v000")
    keys = ["s0000000_v000", "s0000001_v000", "s0000002_v000"]
    assert [s["__key__"] for s in staging.samples(keys)] == ["s0000000_v000"]
    assert staging.failures(keys) == [{"key": "s0000001_v000", "error": "boom"}]


def test_failures_recorded_in_manifest(tmp_path):
    recipe = small_recipe(samples=3)
    plan = shard_plans(recipe)[0]
    staging = Staging(tmp_path, plan)
    keys = [f"s{i:07d}_v000" for i in plan.indices]
    for i, key in enumerate(keys[:2]):
        m = members(fake_sample(i))
        m.pop("__key__")
        staging.put(key, m)
    staging.fail(keys[2], {"key": keys[2], "errors": ["x"]})
    record = write_shard(tmp_path, plan, staging.samples(keys), staging.failures(keys))
    assert record["count"] == 2 and record["keys"] == keys[:2]
    manifest = write_manifest(tmp_path, recipe, [plan])
    assert manifest["samples"] == 2 and manifest["planned_samples"] == 3
    assert manifest["failures"] == [{"key": keys[2], "errors": ["x"]}]
    assert verify(tmp_path) == []


def test_incomplete_manifest(tmp_path):
    recipe = small_recipe()
    plans = shard_plans(recipe)
    manifest = write_manifest(tmp_path, recipe, plans)
    assert manifest["complete"] is False and manifest["samples"] == 0 and manifest["shards"] == []


# ------------------------------------------------------------------------------------------ verify


def test_verify_good_dataset(ds):
    assert verify(ds[0]) == []


def test_verify_bit_flip(ds):
    root, _, _, manifest, _ = ds
    path = root / manifest["shards"][1]["path"]
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x01
    path.write_bytes(bytes(data))
    problems = verify(root)
    assert problems
    assert any("train-000001" in p and "sha256" in p for p in problems)
    assert not any("train-000000" in p for p in problems)


def test_verify_truncated(ds):
    root, _, _, manifest, _ = ds
    path = root / manifest["shards"][0]["path"]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 7])
    problems = verify(root)
    assert any("train-000000" in p and "sha256" in p for p in problems)
    assert any("train-000000" in p and ("unreadable" in p or "keys differ" in p) for p in problems), problems


def test_verify_missing_shard(ds):
    root, _, _, manifest, _ = ds
    (root / manifest["shards"][0]["path"]).unlink()
    problems = verify(root)
    assert any("train-000000" in p and "missing" in p for p in problems)
    assert not any("train-000001" in p for p in problems)


def test_verify_missing_member(tmp_path):
    def missing_depth(i):
        s = fake_sample(i)
        if i == 4:
            del s["depth.exr"]
        return s

    build_dataset(tmp_path, samples=missing_depth)
    problems = verify(tmp_path)
    assert len(problems) == 1
    assert "train-000001" in problems[0] and "s0000004_v000" in problems[0]
    assert "depth.exr" in problems[0]


def test_verify_no_dataset(tmp_path):
    with pytest.raises(FileNotFoundError):
        verify(tmp_path)


# -------------------------------------------------------------------------------------- shard plan


@pytest.mark.parametrize("samples, per_shard", [(1, 1), (5, 3), (6, 3), (10, 1), (7, 100), (101, 10)])
@pytest.mark.parametrize("num_shards", [None, 1, 2, 3, 7])
def test_shard_plans_partition(samples, per_shard, num_shards):
    recipe = small_recipe(samples=samples, samples_per_shard=per_shard)
    plans = shard_plans(recipe)
    flat = [i for p in plans for i in p.indices]
    assert flat == list(range(samples))
    assert all(0 < len(p.indices) <= per_shard for p in plans)
    assert [p.shard for p in plans] == list(range(len(plans)))
    assert len({p.name for p in plans}) == len(plans)
    if num_shards is None:
        assert select_shards(plans, None, None) == plans
        return
    jobs = [select_shards(plans, j, num_shards) for j in range(num_shards)]
    owned = [p.shard for job in jobs for p in job]
    assert sorted(owned) == list(range(len(plans)))  # each shard exactly once
    covered = sorted(i for job in jobs for p in job for i in p.indices)
    assert covered == list(range(samples))


def test_shard_plan_override_count_and_names():
    recipe = small_recipe(split="val", samples_per_shard=4)
    plans = shard_plans(recipe, samples=9)
    assert [p.name for p in plans] == ["val-000000", "val-000001", "val-000002"]
    assert plans[-1].indices == (8,)


def test_growing_samples_keeps_existing_shards():
    small = shard_plans(small_recipe(samples=6, samples_per_shard=3))
    large = shard_plans(small_recipe(samples=10, samples_per_shard=3))
    assert large[: len(small)] == small


# ------------------------------------------------------------------------------------ member names


@pytest.mark.parametrize(
    "outputs, linear, expected",
    [
        (
            ["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal"],
            False,
            ["depth.exr", "mask_obj.png", "mask_tr.png", "meta.json", "normal.exr", "opaque.png", "transparent.png"],
        ),
        (["depth"], False, ["depth.exr", "meta.json"]),
        (["depth"], True, ["depth.exr", "meta.json"]),
        (["transparent", "mask_tr"], True, ["mask_tr.png", "meta.json", "transparent.exr", "transparent.png"]),
        (
            ["opaque", "transparent"],
            True,
            ["meta.json", "opaque.exr", "opaque.png", "transparent.exr", "transparent.png"],
        ),
        (["depth", "depth", "normal"], False, ["depth.exr", "meta.json", "normal.exr"]),
    ],
)
def test_member_names(outputs, linear, expected):
    recipe = recipe_from_dict({"outputs": outputs, "render": {"linear_exr": linear}})
    assert member_names(recipe) == expected


# ----------------------------------------------------------------------------------- prepare_output


def test_prepare_output_new_folder(tmp_path):
    out = tmp_path / "new" / "nested"
    prepare_output(small_recipe(), out, overwrite=False)
    state = json.loads((out / STATE / "recipe.json").read_text())
    assert state["fingerprint"] == recipe_fingerprint(small_recipe())


def test_prepare_output_refuses_different_recipe(tmp_path):
    prepare_output(small_recipe(seed=1), tmp_path, overwrite=False)
    with pytest.raises(DatasetExistsError):
        prepare_output(small_recipe(seed=2), tmp_path, overwrite=False)
    with pytest.raises(DatasetExistsError):
        prepare_output(small_recipe(seed=1, render={"width": 32, "height": 12}), tmp_path, overwrite=False)


def test_prepare_output_resumes_same_recipe_and_more_samples(tmp_path):
    prepare_output(small_recipe(seed=1), tmp_path, overwrite=False)
    (tmp_path / "shards").mkdir()
    (tmp_path / "shards" / "keep.tar").write_bytes(b"x")
    prepare_output(small_recipe(seed=1), tmp_path, overwrite=False)
    prepare_output(small_recipe(seed=1, samples=50), tmp_path, overwrite=False)
    assert (tmp_path / "shards" / "keep.tar").read_bytes() == b"x"  # resume keeps existing work


def test_prepare_output_overwrite_replaces(tmp_path):
    prepare_output(small_recipe(seed=1), tmp_path, overwrite=False)
    build_dataset(tmp_path, small_recipe(seed=1))
    prepare_output(small_recipe(seed=1), tmp_path, overwrite=False)  # resume is fine
    prepare_output(small_recipe(seed=2), tmp_path, overwrite=True)
    assert not (tmp_path / "shards").exists()
    assert not (tmp_path / "manifest.json").exists()
    state = json.loads((tmp_path / STATE / "recipe.json").read_text())
    assert state["fingerprint"] == recipe_fingerprint(small_recipe(seed=2))


def test_prepare_output_refuses_dataset_without_state(tmp_path):
    build_dataset(tmp_path)
    import shutil

    shutil.rmtree(tmp_path / STATE)
    with pytest.raises(DatasetExistsError):
        prepare_output(small_recipe(), tmp_path, overwrite=False)


def test_fingerprint_ignores_only_sample_count():
    base = recipe_fingerprint(small_recipe())
    assert recipe_fingerprint(small_recipe(samples=1000)) == base
    assert recipe_fingerprint(small_recipe(seed=9)) != base
    assert recipe_fingerprint(small_recipe(samples_per_shard=4)) != base


# ------------------------------------------------------------------------------------------ stores


def test_naming_store_writes_nothing(tmp_path, monkeypatch):
    import trimesh

    monkeypatch.chdir(tmp_path)
    mesh = trimesh.creation.box()
    name = NamingStore().mesh(mesh, np.zeros(len(mesh.faces), np.uint8))
    assert name.startswith("meshes/") and name.endswith(".ply")
    assert not any(tmp_path.iterdir())


def test_dataset_store_content_named(tmp_path):
    import trimesh

    from generator.scene.objects.meshes import load_ply

    store = DatasetStore(tmp_path)
    mesh = trimesh.creation.box(extents=[1, 2, 3])
    part = np.arange(len(mesh.faces)) % 2
    a = store.mesh(mesh, part)
    b = store.mesh(mesh.copy(), part)
    assert a == b
    assert len(list((tmp_path / "meshes").iterdir())) == 1
    v, f, p = load_ply(tmp_path / a)
    assert np.allclose(v, mesh.vertices) and np.array_equal(f, mesh.faces) and np.array_equal(p, part)
