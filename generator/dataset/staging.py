"""Crash-safe staging of finished samples under DIR/.opacify/staging/<shard>/<key>/, and the crash
accounting of the samples being rendered there (in-flight markers, crash and failure records).

A staged sample is a folder renamed into place when complete, with its members' sha256: a damaged
one is discarded, never packed. Samples of an existing tar are restaged from it (no re-render).
"""

from __future__ import annotations

import contextlib
import faulthandler
import hashlib
import json
import os
import shutil
import stat
import warnings
from pathlib import Path

from generator.dataset import integrity, layout, lock
from generator.dataset.plan import ShardPlan, plan_keys
from generator.dataset.shards import whole_tar_samples
from generator.storage import StorageError

STAGED_SHA256 = ".sha256.json"  # in each staged sample folder: its members' sha256 (Staging.put)
_DELETE_MARKER = "delete it and run again (it marks a sample being rendered: that sample is rendered again)"
_DELETE_RECORD = "delete it and run again (the sample is rendered again, with a fresh budget of attempts)"


def _is_marker(value) -> bool:
    return isinstance(value, dict) and isinstance(value.get("key"), str)


def rendered_in_the_run(marker: dict) -> bool:
    """Whether an in-flight marker's renderer was the run's main process itself (--workers 1)."""
    run = marker.get("run")
    return isinstance(run, dict) and run.get("pid") == marker.get("pid")


def _is_list_of_dicts(value) -> bool:
    return isinstance(value, list) and all(isinstance(v, dict) for v in value)


class Staging:
    """Per-shard staging of finished samples under DIR/.opacify/staging/<shard>/<key>/."""

    def __init__(self, root: Path, plan: ShardPlan):
        self.dir = Path(root) / layout.STATE / "staging" / plan.name

    def done(self, key: str) -> bool:
        return self.intact(key) or (self.dir / f"{key}.failed.json").exists()

    def put(self, key: str, members: dict[str, bytes]) -> None:
        tmp = self.dir / f"{key}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            tmp.mkdir(parents=True)
            for name, data in members.items():
                (tmp / name).write_bytes(data)
            # the members' sha256, checked before the sample is packed or counted as done (intact)
            (tmp / STAGED_SHA256).write_text(json.dumps({n: hashlib.sha256(d).hexdigest() for n, d in members.items()}))
            shutil.rmtree(self.dir / key, ignore_errors=True)  # a damaged earlier copy, being replaced
            os.replace(tmp, self.dir / key)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise StorageError(tmp, f"could not stage sample {key}", err) from err

    def restage(self, tar: Path, wanted: set[str], expected: set[str] | None = None, cap: int | None = None) -> int:
        """Put the `wanted` samples of a shard tar back into staging (no re-render); of a damaged tar (cut,
        bit-flipped) only the samples that read whole and decode (whole_tar_samples). Returns how many of
        `wanted` the tar holds whole. An entry over `cap` bytes is never read."""
        count = 0
        for sample in whole_tar_samples(tar, expected, cap):
            key = sample.pop("__key__")
            if key in wanted:
                count += 1
                if not self.done(key):
                    self.put(key, sample)
        return count

    def fail(self, key: str, record: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        layout.write_json_atomic(self.dir / f"{key}.failed.json", record)
        (self.dir / f"{key}.crashes.json").unlink(missing_ok=True)  # counted in the record; a retry starts afresh

    # Crash accounting. A worker marks the sample it is rendering as in flight (with its pid and
    # the run it works for: the pid, host and start of the run's main process, generator.dataset.lock);
    # if the worker dies (SIGKILL, os.abort in Blender, OOM kill) while its run lives, the run turns
    # the marker into a crash record (charge_crash), so the retry budget `recipe.retries` also counts
    # crashes. A marker whose run died too (the whole job killed or preempted) is no crash: the next
    # run drops it (forget_earlier_runs).
    def begin(self, key: str, attempt: int, run: dict | None = None) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        layout.write_json_atomic(
            self.dir / f"{key}.inflight.json", {"key": key, "pid": os.getpid(), "attempt": attempt, "run": run}
        )

    def end(self, key: str) -> None:
        (self.dir / f"{key}.inflight.json").unlink(missing_ok=True)

    def inflight(self) -> list[dict]:
        if not self.dir.is_dir():
            return []
        markers = []
        for path in sorted(self.dir.glob("*.inflight.json")):
            try:
                data = path.read_text(errors="replace")
            except FileNotFoundError:  # that sample just finished
                continue
            markers.append(layout.parse_state(data, path, _DELETE_MARKER, _is_marker))
        return markers

    def charge_crash(self, marker: dict, why: str | None, run_id: dict | None) -> bool:
        """Settle the in-flight `marker` of a renderer process that is gone. When it rendered for this run
        (`run_id`, which lives on) and `why` says how it died, that is a crash: recorded as `why`, it uses
        one attempt; returns True. A marker of another (earlier) run, or `why` None (this run stopped the
        process itself, e.g. SIGTERM), is dropped: no attempt used; returns False."""
        crashed = why is not None and lock.same_process(marker.get("run"), run_id)
        if crashed:
            layout.write_json_atomic(
                self.dir / f"{marker['key']}.crashes.json", [*self.crashes(marker["key"]), {"error": why}]
            )
        self.end(marker["key"])
        return crashed

    def forget_earlier_runs(self, keep_failed: bool = False) -> list[str]:
        """At the start of a run (which holds the dataset lock, so no earlier run lives): settle the
        in-flight markers earlier runs left and, unless `keep_failed`, drop their failed records and
        the crashes a living run counted, so failed samples get a fresh budget of attempts.

        A marker of a pool worker or Ray actor whose run died too is no crash (the job was killed).
        Neither is one of a renderer that ran in the run's own process (--workers 1) and left an empty
        fault log (`fault_log`: a SIGKILL writes nothing). A marker whose fault log holds a fatal-signal
        report is a crash the dead process could not count: it is recorded, and such crashes are kept
        from run to run, so the sample that aborts Blender every time ends as failed after
        `recipe.retries` + 1 runs instead of stopping every run. Returns the keys of the markers settled."""
        markers = self.inflight()
        for marker in markers:
            self.end(marker["key"])
        if not keep_failed and self.dir.is_dir():
            for path in self.dir.glob("*.failed.json"):
                path.unlink(missing_ok=True)
            for path in self.dir.glob("*.crashes.json"):
                kept = [c for c in self.crashes(path.name.removesuffix(".crashes.json")) if c.get("in_process")]
                if kept:
                    layout.write_json_atomic(path, kept)
                else:
                    path.unlink(missing_ok=True)
        for marker in markers:
            report = self._fault_report(marker["key"])
            if report and rendered_in_the_run(marker):
                why = (
                    f"the run's own process {marker['pid']} crashed while rendering it "
                    f"(attempt {marker.get('attempt', 0) + 1}): {report}"
                )
                layout.write_json_atomic(
                    self.dir / f"{marker['key']}.crashes.json",
                    [*self.crashes(marker["key"]), {"error": why, "in_process": True}],
                )
        return [m["key"] for m in markers]

    @contextlib.contextmanager
    def fault_log(self, key: str):
        """While a sample renders in the run's own process: Python's faulthandler writes a fatal signal
        (SIGSEGV, SIGABRT, SIGBUS, ...: a crashing Blender) to <key>.fault.log, which the next run reads
        to tell a crash from a killed job (forget_earlier_runs)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"{key}.fault.log"
        was_enabled = faulthandler.is_enabled()
        with open(path, "w") as log:
            faulthandler.enable(file=log)
            try:
                yield
            finally:
                faulthandler.disable()
                if was_enabled:
                    faulthandler.enable()
        path.unlink(missing_ok=True)

    def crashed_in_the_run(self) -> list[str]:
        """The samples an earlier run's own process crashed on (what forget_earlier_runs will record)."""
        return [m["key"] for m in self.inflight() if rendered_in_the_run(m) and self._fault_report(m["key"], keep=True)]

    def _fault_report(self, key: str, keep: bool = False) -> str | None:
        """The first line of a fault log an earlier run left (None: none, or empty); removed unless `keep`."""
        path = self.dir / f"{key}.fault.log"
        try:
            text = path.read_text(errors="replace").strip()
        except OSError:
            return None
        if not keep:
            path.unlink(missing_ok=True)
        return text.splitlines()[0][:200] if text else None

    def crashes(self, key: str) -> list[dict]:
        path = self.dir / f"{key}.crashes.json"
        if not path.exists():
            return []
        return layout.parse_state(path.read_text(errors="replace"), path, _DELETE_RECORD, _is_list_of_dicts)

    def samples(self, keys: list[str]) -> list[dict]:
        """The intact staged samples of `keys`; a damaged one is discarded (the next run renders it)."""
        out = []
        for key in keys:
            folder = self.dir / key
            if not folder.is_dir():
                continue
            problem = self.damage(key)
            if problem is not None:
                warnings.warn(
                    f"staged sample {folder} is damaged ({problem}): discarded, it is rendered again", stacklevel=2
                )
                shutil.rmtree(folder, ignore_errors=True)
                continue
            sample = {"__key__": key}
            sample.update({p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != STAGED_SHA256})
            out.append(sample)
        return out

    def intact(self, key: str) -> bool:
        """Whether `key` is staged with exactly the members put there, byte for byte."""
        return (self.dir / key).is_dir() and self.damage(key) is None

    def damage(self, key: str) -> str | None:
        """What is wrong with the staged folder of `key` (None: intact): every entry must be a regular
        file (a link could pull in any file of the machine), match the sha256 staged with it (a folder
        staged before checksums has none) and decode, as a rebuild decodes (a re-signed .sha256.json
        proves nothing)."""
        folder = self.dir / key
        try:
            entries = list(folder.iterdir())
            odd = sorted(p.name for p in entries if not stat.S_ISREG(p.lstat().st_mode))
            if odd:
                return f"{', '.join(odd)} not a regular file"
            members = {p.name: p.read_bytes() for p in entries if p.name != STAGED_SHA256}
            if (folder / STAGED_SHA256).exists():
                sums = json.loads((folder / STAGED_SHA256).read_text())
                if not isinstance(sums, dict):
                    return f"{STAGED_SHA256} is not a mapping of member sha256"
                if set(sums) != set(members):
                    return f"members {sorted(members)} != staged {sorted(sums)}"
                changed = [n for n, h in sums.items() if hashlib.sha256(members[n]).hexdigest() != h]
                if changed:
                    return f"{', '.join(sorted(changed))} changed since staging"
            return "; ".join(integrity.sample_problems(members)) or None
        except (OSError, ValueError) as err:
            return f"unreadable ({type(err).__name__}: {err})"

    def failures(self, keys: list[str]) -> list[dict]:
        paths = [self.dir / f"{k}.failed.json" for k in keys]
        return [
            layout.parse_state(p.read_text(errors="replace"), p, _DELETE_RECORD, _is_marker)
            for p in paths
            if p.exists()
        ]

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
        try:
            self.dir.parent.rmdir()  # drop the staging folder once no shard is in flight
        except OSError:
            pass


def restage_existing(root: Path, plan: ShardPlan, staging: Staging, cap: int | None = None) -> int:
    """Move the samples of an outdated tar of this shard back into staging (no re-render). Of a damaged
    tar (cut, bit-flipped) only the samples that read whole and decode come back: the rest is rendered."""
    path = Path(root) / "shards" / f"{plan.name}.tar"
    return staging.restage(path, set(plan_keys(plan)), cap=cap) if path.exists() else 0
