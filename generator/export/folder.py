"""Folders Opacify writes its derived output into (exports, benchmark runs): never a user's data.

One guard for every exporter and the benchmark. OUT may never be an input (the dataset, the real
frames), a folder inside one or a folder that holds one. A non-empty OUT is deleted (with
`overwrite`) or written into again (a `resume`) only when it carries the marker file Opacify writes
first into every such folder (``OUTPUT_MARKER``): a stranger's folder, or one written before the
marker existed, is refused, never wiped. An input may be an fsspec URL (a dataset on s3://, ...): OUT is
always a local folder; only inputs on this machine (paths, file:// URLs) can overlap it.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from pathlib import Path

from generator.dataset.target import Target

OUTPUT_MARKER = ".opacify-output.json"


def prepare_folder(
    out: Path, overwrite: bool, *, source: str | Path | Iterable[str | Path], format: str, resume: bool = False
) -> Path:
    """Make OUT ready for a `format` output made from `source` (one input folder or URL, or several);
    returns OUT, created and marked. With `resume`, an earlier output of the same format is kept as it is."""
    out = Path(out)
    sources = [Target.of(s) for s in ([source] if isinstance(source, str | Path | Target) else source)]
    for src in sources:
        if src.on_disk is not None:
            _refuse_overlap(out, src.folder or src.on_disk)
    if out.is_symlink():
        raise FileExistsError(f"{out} is a symbolic link; write into a real folder")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder")
    if out.exists() and any(out.iterdir()):
        marker = _marker(out)
        if marker is None:
            raise FileExistsError(
                f"{out} is not empty and not an Opacify {format} folder ({OUTPUT_MARKER} missing); "
                "refusing to write into or delete it: choose a new or empty folder"
            )
        if overwrite:
            shutil.rmtree(out)
        elif resume and marker.get("format") == format:
            return out
        else:
            raise FileExistsError(f"{out} is not empty; pass overwrite=True (--overwrite) to replace it")
    out.mkdir(parents=True, exist_ok=True)
    marker = {"format": format, "source": [s.source for s in sources]}
    (out / OUTPUT_MARKER).write_text(json.dumps(marker) + "\n")
    return out


def _marker(out: Path) -> dict | None:
    """The marker of an earlier output in OUT; None when there is none (or it is not ours)."""
    path = out / OUTPUT_MARKER
    if path.is_symlink() or not path.is_file():
        return None
    try:
        marker = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return marker if isinstance(marker, dict) else None


def _refuse_overlap(out: Path, source: Path) -> None:
    """OUT and each input must be disjoint trees (compared after resolving links)."""
    out_real, source_real = out.resolve(), source.resolve()
    if out_real == source_real:
        raise FileExistsError(f"{out} is the input {source} itself; write into another folder")
    if source_real in out_real.parents:
        raise FileExistsError(f"{out} is inside the input {source}; write into a folder outside it")
    if out_real in source_real.parents:
        raise FileExistsError(f"{out} holds the input {source}; write into a folder outside it")
