"""A dataset on an object store, end to end: `run --out s3://...` against moto's S3 server on 127.0.0.1
(started here; s3fs talks to it through AWS_ENDPOINT_URL_S3), then every reader on the URL (info,
verify, doctor, the train loaders, stock webdataset, view, report, eval, export) and `opacify add`,
each compared byte for byte with the same recipe run into a local folder.

Renders come from the z-buffer of tests/synthetic.py registered as a renderer (no engine), so the
real pipeline writes both datasets: stages, shard tars, publishes to the URL.
"""

from __future__ import annotations

import io
import json
import shutil
import sys
import tarfile
import uuid
from pathlib import Path

import fsspec
import numpy as np
import pytest
import webdataset as wds
from conftest import tiny_recipe
from synthetic import zbuffer_render

from generator.cli import main
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.shards import CorruptShardError
from generator.dataset.target import Target
from generator.dataset.verify import verify
from generator.render import base as render_base
from generator.run.pipeline import run
from generator.storage import DatasetError
from generator.train import loader

pytest.importorskip("s3fs", reason='the S3 test needs the test extra: pip install -e ".[test]"')
moto_server = pytest.importorskip("moto.server", reason='the S3 test needs the test extra: pip install -e ".[test]"')

BUCKET = "opacify-test"
RENDERER = "test-zbuffer"
MODALITIES = ("transparent", "opaque", "depth", "normal", "mask_obj", "mask_tr", "meta")


class ZBufferRenderer:
    """tests/synthetic.py's z-buffer as a registered renderer: `run(..., renderer=RENDERER)`."""

    capabilities = frozenset({render_base.LABELS, render_base.RGB_PAIR})
    device_used = "cpu"

    def __init__(self, root, **options):
        self.root = Path(root)

    def render(self, desc, needs):
        return zbuffer_render(self.root, desc, opaque=render_base.RGB_PAIR in needs)

    def close(self):
        pass


@pytest.fixture(scope="module")
def s3():
    """moto's S3 server on 127.0.0.1 (an ephemeral port) with one bucket; every s3:// URL of this process
    and its children goes there (AWS_ENDPOINT_URL_S3), with dummy credentials."""
    import s3fs

    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    with pytest.MonkeyPatch.context() as mp:
        for name, value in {
            "AWS_ENDPOINT_URL_S3": f"http://{host}:{port}",
            "AWS_ACCESS_KEY_ID": "testing",
            "AWS_SECRET_ACCESS_KEY": "testing",
            "AWS_DEFAULT_REGION": "us-east-1",
            "AWS_EC2_METADATA_DISABLED": "true",  # never ask an instance-metadata endpoint for credentials
            "AWS_CONFIG_FILE": "/dev/null",
            "AWS_SHARED_CREDENTIALS_FILE": "/dev/null",
        }.items():
            mp.setenv(name, value)
        for name in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL"):  # a developer's own AWS setup
            mp.delenv(name, raising=False)
        s3fs.S3FileSystem.clear_instance_cache()
        s3fs.S3FileSystem().mkdir(BUCKET)
        try:
            yield f"s3://{BUCKET}"
        finally:
            s3fs.S3FileSystem.clear_instance_cache()
            server.stop()


def members(tar_bytes: bytes) -> dict[str, bytes]:
    """A shard tar's members by name; meta.json without its run-dependent timings."""
    out = {}
    with tarfile.open(fileobj=io.BytesIO(tar_bytes)) as tar:
        for info in tar:
            data = tar.extractfile(info).read()
            if info.name.endswith(".meta.json"):
                meta = json.loads(data)
                meta.pop("timings")
                data = json.dumps(meta, sort_keys=True).encode()
            out[info.name] = data
    return out


def shard_members(root) -> dict[str, dict[str, bytes]]:
    target = Target(root)
    return {s["name"]: members(target.read_bytes(s["path"])) for s in read_manifest(target)["shards"]}


def tree(folder: Path) -> dict[str, bytes]:
    """Every file of an export by relative path, but its marker (which names the source)."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != ".opacify-output.json"
    }


def comparable(sample: dict) -> dict:
    return {k: v for k, v in sample.items() if k not in ("__url__", "__local_path__")}


@pytest.mark.slow
def test_s3_dataset_reads_exports_and_grows_like_a_local_one(s3, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(render_base.RENDERERS, RENDERER, f"{__name__}:ZBufferRenderer")
    recipe = tiny_recipe()  # 3 samples in 2 shards
    url, local, staging = f"{s3}/ds", tmp_path / "local", tmp_path / "staging"
    assert run(recipe, url, staging=staging, renderer=RENDERER).failed == 0
    assert run(recipe, local, renderer=RENDERER).failed == 0
    assert shard_members(url) == shard_members(local)
    keys = [k for s in read_manifest(url)["shards"] for k in s["keys"]]

    # info, verify, doctor on the URL
    assert main(["info", url, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["dir"], info["samples"], info["shards"], info["writing"]) == (url, 3, 2, None)
    assert verify(url) == []
    assert main(["verify", url]) == 0
    assert main(["doctor", url]) == 0
    assert f"{url} is healthy" in capsys.readouterr().err

    # the readers: raw samples (sha256 streamed too), the numpy loader, the torch IterableDataset
    raw = list(read_samples(url, check_sha256=True))
    assert [s["__key__"] for s in raw] == keys
    assert raw[0]["__url__"] == f"{url}/shards/train-000000.tar"  # messages and __url__ name the URL
    ours = [comparable(s) for s in raw]
    theirs = [comparable(s) for s in read_samples(local)]
    assert [{k: v for k, v in s.items() if k != "meta.json"} for s in ours] == [
        {k: v for k, v in s.items() if k != "meta.json"} for s in theirs
    ]
    remote, near = list(loader.iter_samples(url, MODALITIES)), list(loader.iter_samples(local, MODALITIES))
    assert [s["__key__"] for s in remote] == keys
    for a, b in zip(remote, near, strict=True):
        for m in MODALITIES[:-1]:
            np.testing.assert_array_equal(a[m], b[m])
    from torch.utils.data import DataLoader

    dataset = loader.OpacifyIterableDataset(url, ("transparent", "depth"), channels_first=True)
    batches = list(DataLoader(dataset, batch_size=None, num_workers=2))  # the 2 shards over 2 workers
    assert sorted(b["__key__"] for b in batches) == keys
    got = {b["__key__"]: b["depth"].numpy() for b in batches}
    for s in near:
        np.testing.assert_array_equal(got[s["__key__"]], s["depth"])

    # stock webdataset: a pipe: URL (any command that writes the object to stdout; here fsspec's,
    # `aws s3 cp URL -` elsewhere), and presigned http URLs through webdataset's own curl opener
    copy = "import fsspec, shutil, sys; shutil.copyfileobj(fsspec.open(sys.argv[1]).open(), sys.stdout.buffer)"
    shards = loader.shard_urls(url)
    piped = [f"pipe:{sys.executable} -c '{copy}' {u}" for u in shards]
    by_key = {s["__key__"]: comparable(s) for s in raw}
    for sample in wds.WebDataset(piped, shardshuffle=False, empty_check=False):
        assert comparable(sample) == by_key[sample["__key__"]]
    monkeypatch.setitem(  # fsspec as webdataset's opener of s3:// (docs/scaling.md)
        wds.gopen_schemes, "s3", lambda u, mode="rb", bufsize=8192, **kw: fsspec.open(u, mode).open()
    )
    opened = list(wds.WebDataset(shards, shardshuffle=False, empty_check=False))
    assert [comparable(s) for s in opened] == [by_key[k] for k in keys]
    if shutil.which("curl"):
        target = Target(url)
        signed = [target.fs.sign(target.path(s["path"])) for s in read_manifest(url)["shards"]]
        stock = list(wds.WebDataset(signed, shardshuffle=False, empty_check=False))
        assert [s["__key__"] for s in stock] == keys
        assert all(comparable(s) == by_key[s["__key__"]] for s in stock)

    # view, report, eval read the URL; their outputs are local and equal the local dataset's
    for where, name in ((url, "remote"), (local, "local")):
        assert main(["view", str(where), "--out", str(tmp_path / f"{name}.png"), "--samples", "3"]) == 0
        assert main(["report", str(where), "--out", str(tmp_path / f"{name}.html"), "--samples", "3"]) == 0
    assert (tmp_path / "remote.png").read_bytes() == (tmp_path / "local.png").read_bytes()
    assert f"<td>{url}</td>" in (tmp_path / "remote.html").read_text()
    predictions = tmp_path / "pred"
    predictions.mkdir()
    for s in near:
        np.save(predictions / f"{s['__key__']}.npy", s["depth"] * 1.02)
    assert main(["eval", str(predictions), url, "--json", str(tmp_path / "remote.json")]) == 0
    assert main(["eval", str(predictions), str(local), "--json", str(tmp_path / "local.json")]) == 0
    assert json.loads((tmp_path / "remote.json").read_text()) == json.loads((tmp_path / "local.json").read_text())

    # exports read the URL (BOP: its meshes too) and write local folders equal to the local dataset's
    for fmt in ("coco", "bop"):
        assert main(["export", url, "--format", fmt, str(tmp_path / f"{fmt}-remote")]) == 0
        assert main(["export", str(local), "--format", fmt, str(tmp_path / f"{fmt}-local")]) == 0
        exported = tree(tmp_path / f"{fmt}-remote")
        assert exported and exported == tree(tmp_path / f"{fmt}-local"), fmt
    marker = json.loads((tmp_path / "coco-remote" / ".opacify-output.json").read_text())
    assert marker["source"] == [url]

    # `opacify add` stages in the run's staging folder and publishes; the URL verifies again
    capsys.readouterr()
    assert main(["add", url, "--outputs", "plane_distance", "--staging", str(staging)]) == 0
    assert main(["add", str(local), "--outputs", "plane_distance"]) == 0
    assert "plane_distance.exr" in read_manifest(url)["members"]
    assert shard_members(url) == shard_members(local)
    assert {f"{k}.plane_distance.exr" for k in keys[:2]} <= set(shard_members(url)["train-000000.tar"])
    assert verify(url) == []
    assert main(["verify", url]) == 0
    assert "writing" not in read_manifest(url)
    assert not list((staging / "shards").glob("*.tar"))  # published: the staging keeps no tars
    assert main(["add", url, "--outputs", "plane_distance", "--staging", str(staging)]) == 0  # nothing left to do
    again = run(recipe, url, staging=staging, renderer=RENDERER)  # the run resumes the extended dataset
    assert (again.rendered, again.failed) == (0, 0)
    depth = {s["__key__"]: s["plane_distance"] for s in loader.iter_samples(url, ("plane_distance",))}
    near = {s["__key__"]: s["plane_distance"] for s in loader.iter_samples(local, ("plane_distance",))}
    assert sorted(depth) == keys
    for key in keys:
        np.testing.assert_array_equal(depth[key], near[key])


def test_a_hostile_shard_at_a_url_is_refused_as_it_streams(synthetic, memory_url):
    """A URL's shard is read once, its entries checked from their headers as they stream: a link entry
    fails the readers naming the URL, or (on_error="skip") ends that shard with a warning."""
    _, folder, _ = synthetic
    url = memory_url
    target = Target(url)
    target.fs.put(str(folder), target.root, recursive=True)
    first, second = read_manifest(url)["shards"]
    link = tarfile.TarInfo(f"{first['keys'][0]}.evil")
    link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
    hostile = io.BytesIO()
    with tarfile.open(fileobj=hostile, mode="w") as tar, tarfile.open(fileobj=target.open(first["path"])) as old:
        tar.addfile(link)  # first: nothing of the shard is yielded before it
        for info in old:
            tar.addfile(info, old.extractfile(info))
    target.fs.pipe_file(target.path(first["path"]), hostile.getvalue())
    with pytest.raises(CorruptShardError, match=f"{url}/shards/train-000000.tar: entry .* is a symbolic link"):
        list(read_samples(url))
    with pytest.raises(DatasetError, match="symbolic link"):
        list(loader.iter_samples(url, ("depth",)))
    with pytest.warns(UserWarning, match="skipping the rest of shard"):
        kept = [s["__key__"] for s in read_samples(url, on_error="skip")]
    assert kept == second["keys"]
    assert any("sha256 mismatch" in p for p in verify(url))


@pytest.fixture
def memory_url():
    url = f"memory://opacify-test/{uuid.uuid4().hex}/ds"
    yield url
    target = Target(url)
    target.fs.rm(target.root, recursive=True)
