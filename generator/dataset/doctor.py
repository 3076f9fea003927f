"""`opacify doctor DIR`: what is wrong with a dataset folder (or URL), each finding with the command
that repairs it. It reads and decodes, like `opacify verify`, and writes nothing.

The repairs are the commands that already exist: `opacify verify DIR --rebuild-manifest` re-derives
the manifest and shard records from the tars and quarantines what is damaged, `opacify run RECIPE
--out DIR` renders what is missing or failed, and a stray file is deleted by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from generator.dataset import layout
from generator.dataset.manifest import read_manifest, read_recipe_state
from generator.dataset.target import Target, is_url
from generator.dataset.verify import verify
from generator.storage import DatasetError

RECIPE = "RECIPE"  # how a repair names the recipe file the dataset was made with


@dataclass(frozen=True)
class Finding:
    problem: str
    repair: str


def diagnose(out: str | Path | Target) -> list[Finding]:
    """Every finding about the dataset at `out` (empty: healthy)."""
    target = Target.of(out)
    name = target.name
    findings, state_ok = [], True
    try:
        state = read_recipe_state(target)
    except DatasetError as err:
        state, state_ok = None, False
        findings.append(Finding(str(err), rebuild(name, with_recipe=True)))
    try:
        manifest = read_manifest(target)
    except (FileNotFoundError, DatasetError) as err:
        if not target.names("shards"):
            return findings + [Finding(f"no dataset at {name}: nothing rendered yet", run_command(name))]
        return findings + [Finding(str(err), rebuild(name, with_recipe=state is None or not state_ok))]
    writer = target.writer(manifest)
    if writer is not None:
        who = f"{writer.get('command', 'opacify')} (pid {writer.get('pid')} on {writer.get('host')})"
        return findings + [Finding(f"{name} is being written by {who}", "wait for it to finish, then run doctor again")]
    findings += _staging_findings(target)
    problems = verify(target)
    for problem in problems:
        findings.append(Finding(problem, _repair(problem, name, state is None)))
    if state is None and state_ok:
        findings.append(
            Finding(f"{target.location(layout.RECIPE_STATE)} is missing: a run cannot resume", rebuild(name, True))
        )
    if not manifest["complete"] or manifest["failures"]:
        todo = f"{manifest['samples']} of {manifest['planned_samples']} samples done"
        failed = f", {len(manifest['failures'])} failed" if manifest["failures"] else ""
        findings.append(Finding(f"{name} is incomplete ({todo}{failed})", run_command(name)))
    return findings


def rebuild(name: str, with_recipe: bool) -> str:
    return f"opacify verify {name} --rebuild-manifest" + (f" --recipe {RECIPE}" if with_recipe else "")


def run_command(name: str) -> str:
    return f"opacify run {RECIPE} --out {name}   ({RECIPE}: the recipe file the dataset was made with)"


def _repair(problem: str, name: str, no_state: bool) -> str:
    """The command that repairs one `verify` problem."""
    stray = "not named by manifest.json" in problem or "twice" in problem  # a stray file, a copy of a listed shard
    if problem.startswith("shards/") and stray:
        rel = problem.split(":", 1)[0]
        return f"delete {name}/{rel}" if is_url(name) else f"rm {Path(name) / rel}"
    # the manifest's own arithmetic, a changed or damaged shard, an unlisted planned tar: re-derived from
    # the tars (damaged ones quarantined), then the run renders what was lost
    return f"{rebuild(name, no_state)}  then  {run_command(name)}"


def _staging_findings(target: Target) -> list[Finding]:
    """Damaged state files of the staging folder (local datasets): each deleted by name."""
    if not target.local:
        return []
    findings = []
    for path in sorted((target.folder / layout.STATE / "staging").glob("*/*.json")):
        if not path.name.endswith((".inflight.json", ".failed.json", ".crashes.json")):
            continue
        try:
            layout.parse_state(path.read_bytes(), path, "", lambda v: isinstance(v, dict | list))
        except DatasetError as err:
            findings.append(Finding(str(err).removesuffix("; "), f"rm {path}"))
    return findings
