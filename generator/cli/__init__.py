"""`opacify` command line: run, validate, add, eval, info, verify, doctor, export, view, report,
benchmark, complete, assets (generator/cli/app.py builds one parser per command; `opacify COMMAND
--help` says the rest).

Exit codes: 0 ok, 1 samples failed or verification found problems, 2 bad input (recipe, folder),
3 storage error (disk full, unwritable output: free space and re-run to resume),
130 interrupted (re-run the same command to resume).
"""

from generator.cli.app import main  # noqa: F401 - the `opacify` entry point (pyproject scripts)
