"""Streaming loaders over an Opacify dataset's WebDataset shards.

``iter_samples(root)`` is a plain numpy iterator (no torch needed); ``OpacifyIterableDataset`` is a
``torch.utils.data.IterableDataset`` over the same pipeline, available when torch is installed
(``pip install "opacify[train]"``). Both read the shards with the webdataset library, decode only
the members of the modalities asked for, and yield dicts keyed by modality name:

| modality | member | array |
| --- | --- | --- |
| ``transparent``, ``opaque`` | ``*.png`` | uint8 (H, W, 3) RGB |
| ``mask_obj`` | ``mask_obj.png`` | uint16 (H, W) instance ids |
| ``mask_tr`` | ``mask_tr.png`` | uint8 (H, W) 0/1 |
| ``depth`` | ``depth.exr`` (``Z``) | float32 (H, W) metres |
| ``normal`` | ``normal.exr`` (``X, Y, Z``) | float32 (H, W, 3) |
| ``transparent_linear``, ``opaque_linear`` | ``transparent.exr`` / ``opaque.exr`` | float32 (H, W, 3) |
| ``stokes`` | ``stokes.exr`` (``S0..S3``) | float32 (H, W, 4), colour: (H, W, 4, 3) |
| ``polarizers`` | ``polarizers.exr`` (``I0, I45, I90, I135``) | float32 (H, W, 4), colour: (H, W, 4, 3) |
| ``dolp``, ``aolp``, ``pol_raw``, ``plane_distance`` | ``*.exr`` | float32 (H, W), colour: (H, W, 3) |
| ``depth_raw`` | ``depth_raw.png`` | uint16 (H, W) simulated sensor depth, millimetres, 0 = invalid |
| ``meta`` | ``meta.json`` | dict |

plus ``__key__`` (the sample key) and ``__url__`` (the shard). ``root`` is a dataset folder or an
fsspec URL (``s3://bucket/ds``, ``gs://...``; s3 needs ``pip install "opacify[s3]"``): a URL's shards
stream through fsspec, one sequential read each, nothing downloaded first. Shard order is the
manifest's, or a permutation drawn from ``(seed, epoch)`` with ``shuffle_shards=True``;
``shuffle_buffer > 0`` adds webdataset's seeded sample-level buffer shuffle. The member and channel tables live in
``generator.train.decoders`` (shared with ``opacify_handler``, the handler for stock webdataset decoding).
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterable, Iterator
from importlib.util import find_spec
from pathlib import Path

import numpy as np

from generator.dataset.manifest import member_cap_of, read_manifest
from generator.dataset.reader import ShardStream, shard_stream
from generator.dataset.target import Target
from generator.image_codecs import decode_png
from generator.train.decoders import EXR_CHANNELS, MODALITIES, decode_exr

DEFAULT_MODALITIES = ("transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "meta")


def decode_member(member: str, data: bytes):
    """Decode one tar member by name (``depth.exr``, ``mask_obj.png``, ``meta.json``, ...)."""
    ext = member.rsplit(".", 1)[-1]
    if ext == "json":
        return json.loads(data)
    if ext == "png":
        return decode_png(data)
    if ext == "exr":
        return decode_exr(data, EXR_CHANNELS.get(member))
    return data


def opacify_decoder(key: str, data: bytes):
    """A webdataset decoder handler for Opacify members (``wds.WebDataset(...).decode(opacify_decoder)``)."""
    member = key.lstrip(".")  # webdataset passes ".<member>"
    if member.rsplit(".", 1)[-1] in ("json", "png", "exr"):
        return decode_member(member, data)
    return None  # not ours: let other handlers (or raw bytes) take it


def shard_urls(root: str | Path | Target) -> list[str]:
    """The manifest's shards of a dataset folder or URL, as local paths or URLs (what ``__url__`` says)."""
    target = Target.of(root)
    return [target.location(s["path"]) for s in read_manifest(target)["shards"]]


def order_shards(urls: list[str], shuffle: bool, seed: int, epoch: int = 0) -> list[str]:
    """Manifest order, or a permutation that depends only on ``(seed, epoch)``."""
    if not shuffle:
        return list(urls)
    perm = np.random.default_rng([seed, epoch]).permutation(len(urls))
    return [urls[i] for i in perm]


def _check_modalities(modalities: Iterable[str]) -> tuple[str, ...]:
    modalities = tuple(modalities)
    unknown = [m for m in modalities if m not in MODALITIES]
    if unknown:
        raise ValueError(f"unknown modalities {unknown}; known: {', '.join(MODALITIES)}")
    return modalities


def _rename(modalities: tuple[str, ...]):
    def rename(sample: dict) -> dict:
        out = {"__key__": sample["__key__"], "__url__": sample.get("__url__")}
        for m in modalities:
            member = MODALITIES[m][0]
            if member not in sample:
                raise KeyError(
                    f"sample {sample['__key__']} in {sample.get('__url__')} has no {member} "
                    f"(modality {m!r}); members: {sorted(k for k in sample if not k.startswith('__'))}"
                )
            out[m] = sample[member]
        return out

    return rename


def pipeline(
    root: str | Path | Target,
    modalities: Iterable[str] = DEFAULT_MODALITIES,
    shuffle_shards: bool = False,
    seed: int = 0,
    epoch: int = 0,
    shuffle_buffer: int = 0,
    urls: list[str] | None = None,
) -> ShardStream:
    """The webdataset pipeline both loaders iterate (splits shards over torch workers when used in one).
    ``root`` is a dataset folder or an fsspec URL (``s3://bucket/ds``): its shards are streamed through
    fsspec (generator.dataset.reader.shard_stream)."""
    modalities = _check_modalities(modalities)
    target = Target.of(root)
    root = target.name
    manifest = read_manifest(target)
    if urls is None:
        missing = [m for m in modalities if MODALITIES[m][0] not in manifest["members"]]
        if missing:
            raise KeyError(
                f"{root} has no {', '.join(missing)} (members: {', '.join(manifest['members'])}); "
                "`opacify add` can add stokes / plane_distance"
            )
        urls = [target.location(s["path"]) for s in manifest["shards"]]
    urls = order_shards(urls, shuffle_shards, seed, epoch)
    wanted = {MODALITIES[m][0] for m in modalities}
    ds = shard_stream(urls, member_cap_of(manifest), select_files=lambda name: name.partition(".")[2] in wanted)
    if shuffle_buffer > 0:
        ds = ds.shuffle(shuffle_buffer, rng=random.Random(seed * 1_000_003 + epoch))
    return ds.decode(opacify_decoder).map(_rename(modalities))


def iter_samples(root: str | Path | Target, modalities: Iterable[str] = DEFAULT_MODALITIES, **kwargs) -> Iterator[dict]:
    """Numpy iterator over the samples of a dataset folder or URL (see the module docstring)."""
    return iter(pipeline(root, modalities, **kwargs))


def to_torch(sample: dict, channels_first: bool = False) -> dict:
    """numpy arrays -> torch tensors (uint16 ids become int32; ``channels_first`` makes images C x H x W)."""
    import torch  # noqa: PLC0415 - torch is optional (the train extra): iter_samples needs none

    out = {}
    for k, v in sample.items():
        if isinstance(v, np.ndarray):
            if v.dtype == np.uint16:
                v = v.astype(np.int32)
            if channels_first and v.ndim == 3:
                v = np.moveaxis(v, -1, 0)
            v = torch.from_numpy(np.ascontiguousarray(v))
        out[k] = v
    return out


def have_torch() -> bool:
    return find_spec("torch") is not None


def _make_torch_dataset():
    try:  # torch is optional (pip install "opacify[train]")
        from torch.utils.data import IterableDataset  # noqa: PLC0415 - torch is optional (the train extra): the ImportError says how to install it
    except ImportError as err:
        raise ImportError('OpacifyIterableDataset needs torch: pip install "opacify[train]"') from err

    class OpacifyIterableDataset(IterableDataset):
        """``torch.utils.data.IterableDataset`` over a dataset folder or fsspec URL; works with
        ``DataLoader(num_workers=N)`` (webdataset splits the shards over the workers). Call
        ``set_epoch(e)`` to draw a new shard order each epoch (with ``shuffle_shards``)."""

        def __init__(
            self,
            root,
            modalities=DEFAULT_MODALITIES,
            shuffle_shards: bool = False,
            seed: int = 0,
            shuffle_buffer: int = 0,
            channels_first: bool = False,
            transform=None,
        ):
            super().__init__()
            target = Target.of(root)  # kept as a path or a URL string: workers pickle it
            self.root, self.modalities = target.folder or target.url, _check_modalities(modalities)
            self.shuffle_shards, self.seed, self.shuffle_buffer = shuffle_shards, seed, shuffle_buffer
            self.channels_first, self.transform, self.epoch = channels_first, transform, 0
            self.urls = shard_urls(root)

        def set_epoch(self, epoch: int) -> None:
            self.epoch = epoch

        def __iter__(self):
            for sample in pipeline(
                self.root,
                self.modalities,
                self.shuffle_shards,
                self.seed,
                self.epoch,
                self.shuffle_buffer,
                urls=self.urls,
            ):
                if self.transform is not None:
                    sample = self.transform(sample)
                yield to_torch(sample, self.channels_first)

    OpacifyIterableDataset.__module__ = __name__
    return OpacifyIterableDataset


_LAZY: dict = {}


def __getattr__(name: str):
    """``OpacifyIterableDataset`` is built on first use, so this module imports fine without torch."""
    if name == "OpacifyIterableDataset":
        if name not in _LAZY:
            _LAZY[name] = _make_torch_dataset()
        return _LAZY[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
