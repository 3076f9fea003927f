"""The export folder OUT: empty or new, or (with overwrite) an earlier export that may be replaced."""

from __future__ import annotations

import shutil
from pathlib import Path


def prepare_folder(out: Path, overwrite: bool, marker: str | None = None) -> Path:
    """Make OUT ready for an export. A non-empty OUT is replaced only with `overwrite`, and, when the
    format names a `marker` file every export of it writes, only if OUT has it (never a stranger's folder)."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} is not empty; pass overwrite=True (--overwrite) to replace it")
        if marker is not None and not (out / marker).exists():
            raise FileExistsError(
                f"{out} is not empty and not an earlier export ({marker} missing); refusing to delete it"
            )
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out
