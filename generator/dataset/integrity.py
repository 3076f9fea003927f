"""Checks that keep damaged or hostile data out of a dataset: sample keys, member
decoding and output paths named by data (generator.storage.asset_path guards the paths meta.json names).

A dataset may come from anywhere (a download, a shared drive): nothing read from it may name a
file outside its folder, or outside an export's folder, and bytes that do not decode must never
be blessed with a fresh checksum. Pure: no bpy, no dataset state.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from generator.image_codecs import read_exr_bytes
from generator.storage import DatasetError

KEY_PATTERN = re.compile(r"s[0-9]{7,}_v[0-9]{3,}")  # scene.sample_key: s{scene:07d}_v{view:03d}
KEY_RULE = "s<scene:07d>_v<view:03d>, e.g. s0000012_v003"


def is_key(key) -> bool:
    return isinstance(key, str) and KEY_PATTERN.fullmatch(key) is not None


def check_key(key, where: str) -> str:
    """`key` if it is a sample key (a safe file name), else DatasetError naming `where`."""
    if not is_key(key):
        raise DatasetError(f"{where}: sample key {str(key)[:120]!r} is not a dataset key (allowed: {KEY_RULE})")
    return key


# The largest member a sample may hold: this many float32 channels of its size, uncompressed, plus
# headers (per_object_*.exr has one channel per object, stokes.exr 12). A tar entry over the cap is
# refused from its header, before a byte of it is read into memory.
MEMBER_CAP_CHANNELS = 128
MEMBER_CAP_SLACK = 1 << 20


def member_cap(width: int, height: int) -> int:
    """Bytes one member of a `width` x `height` sample may have (docs/dataset-format.md)."""
    return MEMBER_CAP_CHANNELS * 4 * int(width) * int(height) + MEMBER_CAP_SLACK


_ENTRY_KINDS = (
    ("issym", "a symbolic link"),
    ("islnk", "a hard link"),
    ("isdir", "a directory"),
    ("isdev", "a device or fifo"),
)


def entry_problem(info, cap: int | None = None) -> str | None:
    """Why a shard's tar entry (a tarfile.TarInfo) is not a sample member (None: it is). The one rule of
    the reader, verify, rebuild and the exports: a regular file named `<key>.<member>` with a sample key,
    at most `cap` bytes."""
    key, _, member = info.name.partition(".")
    if not info.isreg():
        kind = next((what for test, what in _ENTRY_KINDS if getattr(info, test)()), "not a regular file")
        return f"entry {info.name[:120]!r} is {kind}, not a member file"
    if not is_key(key):
        return (
            f"entry {info.name[:120]!r} is not <key>.<member> with a sample key "
            f"({key[:120]!r} is not a dataset key; allowed: {KEY_RULE})"
        )
    if not member:
        return f"entry {info.name[:120]!r} is not <key>.<member> with a sample key (no member name)"
    if cap is not None and info.size > cap:
        return f"entry {info.name[:120]!r} is {info.size} bytes, over the {cap}-byte cap of a member of this size"
    return None


def strict_json(data: bytes):
    """Parse UTF-8 JSON, refusing NaN / Infinity (meta.json is strict JSON)."""

    def reject(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(data.decode("utf-8"), parse_constant=reject)


def member_problem(name: str, data: bytes, size: tuple[int, int] | None = None) -> str | None:
    """Why one member's bytes do not decode (None: they do). `size` = (width, height) of the
    sample: its images must have it. PNG via OpenCV, EXR via generator.image_codecs, JSON strictly."""
    ext = name.rsplit(".", 1)[-1].lower()
    try:
        if ext == "png":
            import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

            array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if array is None:
                return f"{name} does not decode as PNG ({len(data)} bytes)"
        elif ext == "exr":
            channels = read_exr_bytes(data)
            if not channels:  # OpenEXR warns and returns no channel when pixel data is corrupt
                return f"{name} does not decode as EXR (no readable channel, {len(data)} bytes)"
            array = next(iter(channels.values()))
        elif ext == "json":
            strict_json(data)
            return None
        else:
            return None
    except Exception as err:  # noqa: BLE001 - any decoder error means the member is damaged
        return f"{name} does not decode as {ext.upper()} ({type(err).__name__}: {str(err)[:160]})"
    if size is not None and tuple(array.shape[:2]) != (size[1], size[0]):
        return f"{name} is {array.shape[1]}x{array.shape[0]}, meta.json says {size[0]}x{size[1]}"
    return None


def sample_problems(members: dict[str, bytes], expected: set[str] | None = None) -> list[str]:
    """Why one sample (member name -> bytes) is damaged: missing members, members that do not
    decode, images of another size than meta.json's. Empty list: whole."""
    problems = []
    if expected is not None and not expected <= set(members):
        problems.append(f"missing members {sorted(expected - set(members))}")
    size = None
    if "meta.json" in members:
        try:
            meta = strict_json(members["meta.json"])
        except ValueError as err:
            return [*problems, f"meta.json does not decode as strict JSON ({type(err).__name__}: {str(err)[:160]})"]
        if not isinstance(meta, dict):
            return [*problems, "meta.json is not a JSON object"]
        w, h = meta.get("width"), meta.get("height")
        size = (w, h) if isinstance(w, int) and isinstance(h, int) else None
    for name in sorted(members):
        if name != "meta.json":
            problem = member_problem(name, members[name], size)
            if problem:
                problems.append(problem)
    return problems


def inside(out, *parts) -> Path:
    """OUT/parts... for an output file whose name comes from data; DatasetError when it would
    land outside OUT (an absolute or '..' part, a key like /abs/path/EVIL)."""
    path = Path(out).joinpath(*map(str, parts))
    if not path.resolve().is_relative_to(Path(out).resolve()):
        raise DatasetError(
            f"refusing to write {path}: it is outside the output folder {out} "
            "(a sample key or id in the dataset is not a safe file name)"
        )
    return path
