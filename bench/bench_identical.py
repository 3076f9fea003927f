"""Byte-identity of every output between two versions of the code (a refactor must not change data).

Renders each shipped recipe at a tiny size with the code of a git revision (``--ref``, default
``HEAD``) and with the working tree, then compares every file of the two datasets: shard tars
member by member (name and bytes), everything else whole. Prints one line per recipe and a list of
differing members; exits 1 when anything differs beyond ``--allow`` patterns.

    python bench/bench_identical.py --ref a4c4bca
    python bench/bench_identical.py --ref a4c4bca --recipes recipes/underwater_markers.yaml \
        --allow 'depth_raw.png'   # members a change is expected to alter

Run-to-run determinism is part of the contract (a sample's pixels do not depend on what the
process rendered before), so any difference is a behaviour change.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VOLATILE = ("*.lock", ".opacify/*")  # the writer's lock and run records, not data


def drop_clock(doc):
    if isinstance(doc, dict):
        return {k: drop_clock(v) for k, v in doc.items() if k not in ("timings", "seconds")}
    return [drop_clock(v) for v in doc] if isinstance(doc, list) else doc


def stable(name: str, data: bytes) -> bytes:
    """The bytes that must not change: JSON without measured wall-clock seconds (``timings``, ``seconds``),
    and the manifest without shard checksums (the shards' members are compared one by one)."""
    if not name.endswith(".json"):
        return data
    doc = drop_clock(json.loads(data))
    if isinstance(doc, dict):
        for shard in doc.get("shards", []) if name.endswith("manifest.json") else []:
            shard.pop("sha256", None)
            shard.pop("bytes", None)
    return json.dumps(doc, sort_keys=True).encode()


def checkout(ref: str, dst: Path) -> Path:
    """The ``generator/`` and ``recipes/`` trees of REF (or of the working tree for ``ref=None``)."""
    dst.mkdir(parents=True, exist_ok=True)
    if ref is None:
        subprocess.run(["cp", "-r", str(ROOT / "generator"), str(ROOT / "recipes"), str(dst)], check=True)
    else:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", ref, "generator", "recipes"], check=True, capture_output=True
        ).stdout
        tarfile.open(fileobj=io.BytesIO(archive)).extractall(dst, filter="data")
    return dst


def render(code: Path, recipe: str, out: Path, args) -> float:
    env = {**os.environ, "PYTHONPATH": str(code)}
    cmd = [
        sys.executable,
        "-m",
        "generator.cli",
        "run",
        str(code / recipe),
        "--out",
        str(out),
        "--samples",
        str(args.samples),
        "--resolution",
        args.resolution,
        "--render-samples",
        str(args.render_samples),
        "--progress",
        "jsonl",
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=code, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{recipe} failed with {code}:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def contents(root: Path) -> dict[str, str]:
    """Relative name (tar members as ``shard.tar/member``) -> sha256 of the bytes."""
    out = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if any(fnmatch.fnmatch(rel, pat) for pat in VOLATILE):
            continue
        if path.suffix == ".tar":
            with tarfile.open(path) as tar:
                for m in tar.getmembers():
                    if m.isfile():
                        data = stable(m.name, tar.extractfile(m).read())
                        out[f"{rel}/{m.name}"] = hashlib.sha256(data).hexdigest()
        else:
            out[rel] = hashlib.sha256(stable(rel, path.read_bytes())).hexdigest()
    return out


def compare(a: dict[str, str], b: dict[str, str], allow: list[str]) -> tuple[list[str], list[str]]:
    differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    allowed = [k for k in differ if any(fnmatch.fnmatch(k.rsplit("/", 1)[-1], p) for p in allow)]
    return [k for k in differ if k not in allowed], allowed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", default="HEAD", help="git revision to compare the working tree with")
    ap.add_argument(
        "--recipes",
        nargs="*",
        default=sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "recipes").glob("*.yaml")),
    )
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--resolution", default="48x36")
    ap.add_argument("--render-samples", type=int, default=2)
    ap.add_argument("--allow", nargs="*", default=[], help="member-name patterns allowed to differ")
    ap.add_argument("--work", type=Path, default=None, help="keep the renders here (default: temp)")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="opacify-identical-"))
    ref_code = checkout(args.ref, work / "ref")
    new_code = checkout(None, work / "new")
    print(f"{'recipe':28s} {'files':>6s} {'ref s':>7s} {'new s':>7s}  result")
    failed = False
    for recipe in args.recipes:
        name = Path(recipe).stem
        t_ref = render(ref_code, recipe, work / "out-ref" / name, args)
        t_new = render(new_code, recipe, work / "out-new" / name, args)
        a, b = contents(work / "out-ref" / name), contents(work / "out-new" / name)
        differ, allowed = compare(a, b, args.allow)
        verdict = (
            "identical"
            if not differ and not allowed
            else (f"{len(allowed)} allowed differences" if not differ else f"{len(differ)} DIFFER")
        )
        print(f"{name:28s} {len(a):6d} {t_ref:7.1f} {t_new:7.1f}  {verdict}")
        for k in differ[:20]:
            print(f"    differs: {k}")
        failed |= bool(differ)
    print(f"renders in {work}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
