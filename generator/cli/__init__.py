"""`opacify` command line: run, validate, add, info, verify, doctor, export, view, report, eval, benchmark,
assets.

Exit codes: 0 ok, 1 samples failed or verification found problems, 2 bad input (recipe, folder),
3 storage error (disk full, unwritable output: free space and re-run to resume),
130 interrupted (re-run the same command to resume).
"""

from generator.cli.app import main  # noqa: F401 - the `opacify` entry point (pyproject scripts)
