"""Entry script for a real Blender binary: the `opacify` CLI inside Blender.

    blender -b --factory-startup --python-exit-code 2 -P generator/blender_entry.py -- \\
        run recipes/tabletop.yaml --out data/tabletop --shard 3 --num-shards 16

Arguments after `--` are exactly the `opacify` CLI's. Blender's Python must be able to import the
`generator` package and its dependencies: either run Blender with `--python-use-system-env` and
PYTHONPATH pointing at this checkout and the venv's site-packages, or `pip install` Opacify into
Blender's own Python. `python -m generator.blender_entry --path` prints this file's path.
"""

from __future__ import annotations

import sys
from pathlib import Path

HELP = """opacify: cannot import the `generator` package or its dependencies inside Blender ({error}).
Either
  PYTHONPATH={root}:<venv>/lib/python3.11/site-packages blender -b --python-use-system-env -P {script} -- ...
or install into Blender's Python:
  <blender>/<version>/python/bin/python3.11 -m pip install {root}
"""


def cli_args(argv: list[str]) -> list[str]:
    """The arguments after Blender's `--` separator (all of them when there is none)."""
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if argv[1:] == ["--path"]:
        print(Path(__file__).resolve())
        return 0
    try:
        from generator.cli import main as opacify  # noqa: PLC0415 - inside Blender the package may not import: the ImportError prints how to fix that
    except ImportError as err:
        root = Path(__file__).resolve().parents[1]
        sys.stderr.write(HELP.format(error=err, root=root, script=Path(__file__).resolve()))
        return 2
    args = cli_args(argv)
    if "--workers" in args and args[args.index("--workers") + 1] != "1" and _inside_blender_binary():
        sys.stderr.write(
            "opacify: inside a Blender binary run one worker per process; "
            "scale out with --shard I --num-shards N (one Blender per shard job)\n"
        )
        return 2
    return opacify(args)


def _inside_blender_binary() -> bool:
    try:
        import bpy  # noqa: PLC0415 - a probe: is this a Blender binary (bpy loads only here)
    except ImportError:
        return False
    return bool(bpy.app.binary_path) and Path(bpy.app.binary_path).name.startswith("blender")


if __name__ == "__main__":
    sys.exit(main())
