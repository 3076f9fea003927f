"""Shared by the benches: run a frozen copy of `generator/` and `recipes/`.

A bench compares runs that take minutes; in a checkout that is being edited meanwhile, the runs
would otherwise import different code (or a recipe model that changed between the driver writing
a recipe and a child reading it). `snapshot(work)` copies both folders to WORK/snapshot once, puts
it first on this process's sys.path and returns it; children get it through `child_env(snap)` and
run with `cwd=snap`. `--no-snapshot` in the benches uses the live checkout instead.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def snapshot(work: Path, enabled: bool = True) -> Path:
    if not enabled:
        sys.path.insert(0, str(ROOT))
        return ROOT
    dst = Path(work) / "snapshot"
    if not dst.exists():
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        shutil.copytree(ROOT / "generator", dst / "generator", ignore=ignore)
        shutil.copytree(ROOT / "recipes", dst / "recipes", ignore=ignore)
    sys.path.insert(0, str(dst))
    for name in [m for m in sys.modules if m == "generator" or m.startswith("generator.")]:
        del sys.modules[name]
    return dst


def child_env(snap: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(snap) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def add_work_args(ap) -> None:
    """The --out / --no-snapshot flags every bench shares."""
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temp folder)")
    ap.add_argument(
        "--no-snapshot",
        action="store_true",
        help="import the live checkout instead of a frozen copy of generator/ + recipes/",
    )


def prepare_work(args, prefix: str) -> tuple[Path, Path]:
    """(work folder, code folder) from the parsed add_work_args flags."""
    work = args.out or Path(tempfile.mkdtemp(prefix=prefix))
    work.mkdir(parents=True, exist_ok=True)
    return work, snapshot(work, not args.no_snapshot)
