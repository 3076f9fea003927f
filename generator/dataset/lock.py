"""One writer per dataset folder: DIR/.opacify/lock, held for the whole `opacify run` / `opacify add`.

The lock is an `fcntl.flock` on the lock file (the kernel drops it when the holder dies, however it
dies), and the file names the holder (pid, host, process start, command) for the message a second
writer gets. A `--shard I --num-shards N` job of a SLURM array shares DIR/.opacify/lock with the
other jobs (LOCK_SH) and holds DIR/.opacify/lock-I-of-N alone, so the jobs of one array run side by
side while a run of the whole plan (or `opacify add`) excludes them all.

Where the filesystem has no flock (ENOLCK: some NFS mounts without a lock daemon, FUSE), the lock
file itself is the lock (DIR/.opacify/lock.pid, created with O_EXCL) and is stale when its holder's
pid is dead on this host; the jobs of an array then hold only their own lock-I-of-N.pid. Only the
local folder is locked: with an fsspec URL --out that is the staging folder, so two
machines writing one URL through different staging folders are not kept apart.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from datetime import UTC, datetime
from pathlib import Path

LOCK = "lock"  # in DIR/.opacify/
RETRY_S = 0.5  # how long a writer waits for a lock a reader (`opacify info`) is only probing
NO_FLOCK = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS}


class DatasetLocked(RuntimeError):
    """Another writer holds the dataset folder; `holder` is what its lock file says about it."""

    def __init__(self, root, holder: dict | None):
        self.holder = holder
        super().__init__(
            f"{root} is being written by another opacify process ({describe(holder)}); wait for it "
            "to finish or stop it, then run again - two writers would render the same samples twice"
        )


def describe(holder: dict | None) -> str:
    if not holder:
        return "holder unknown"
    return (
        f"{holder.get('command', 'opacify')}, pid {holder.get('pid')} on {holder.get('host')}, "
        f"started {holder.get('started')}"
    )


def process_start(pid: int) -> str | None:
    """The start time of process `pid` in clock ticks since boot (tells a reused pid apart), None when
    there is no such process (or a zombie). Linux /proc; elsewhere "?" for a live pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    except OSError:
        return "?" if _pid_exists(pid) else None
    fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state is field 3, starttime field 22
    return None if fields[0] in ("Z", "X") else fields[19]


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def this_process(command: str = "opacify") -> dict:
    """Who holds a lock: also the run id written into in-flight markers (generator.dataset.staging.Staging)."""
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "start": process_start(os.getpid()),
        "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": command,
    }


def same_process(a: dict | None, b: dict | None) -> bool:
    return bool(a and b) and all(a.get(k) == b.get(k) for k in ("pid", "host", "start"))


def is_alive(holder: dict) -> bool:
    """False only when the holder surely is dead: on this host, and its pid gone or reused."""
    if holder.get("host") != socket.gethostname():
        return True
    start = process_start(int(holder["pid"]))
    return start is not None and holder.get("start") in (None, "?", start)


class DatasetLock:
    """`with DatasetLock(root, command="opacify run"):` - raises DatasetLocked when another writer holds it."""

    def __init__(self, root, command: str = "opacify", shard: int | None = None, num_shards: int | None = None):
        self.state = Path(root) / ".opacify"
        self.command = command
        self.me = this_process(command)
        part = None if num_shards is None else f"{LOCK}-{shard}-of-{num_shards}"
        # (path, flock mode): the whole plan alone, or its part alone and the whole shared with the other parts
        self.wanted = [(LOCK, fcntl.LOCK_EX)] if part is None else [(LOCK, fcntl.LOCK_SH), (part, fcntl.LOCK_EX)]
        self._held: list = []  # open files (flock) or paths (O_EXCL fallback)

    def __enter__(self) -> DatasetLock:
        self.state.mkdir(parents=True, exist_ok=True)
        try:
            for name, mode in self.wanted:
                self._held.append(self._take(self.state / name, mode))
        except BaseException:
            self.release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def _take(self, path: Path, mode: int):
        f = open(path, "a+")  # never removed or replaced: a waiting writer would lock a stale inode
        try:
            _flock_retrying(f, mode)
        except BlockingIOError:
            f.close()
            raise DatasetLocked(self.state.parent, _blocker(path)) from None
        except OSError as err:
            f.close()
            if err.errno not in NO_FLOCK:
                raise
            if mode == fcntl.LOCK_SH:  # a file cannot be held shared: the array's jobs hold only their own
                return None
            return self._take_exclusive_file(path.with_name(path.name + ".pid"))
        if mode == fcntl.LOCK_EX:
            _write_holder(f, self.me)
        return f

    def _take_exclusive_file(self, path: Path) -> Path:
        """No flock here: the file is the lock; a holder dead on this host leaves a stale one, removed."""
        for _ in range(2):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                holder = read_holder(path)
                if holder is not None and not is_alive(holder):
                    path.unlink(missing_ok=True)  # stale: its writer died without removing it
                    continue
                raise DatasetLocked(self.state.parent, holder) from None
            with os.fdopen(fd, "w") as f:
                json.dump(self.me, f)
            return path
        raise DatasetLocked(self.state.parent, read_holder(path))

    def release(self) -> None:
        for held in reversed(self._held):
            if isinstance(held, Path):
                held.unlink(missing_ok=True)
            elif held is not None:
                held.close()  # closing drops the flock
        self._held = []


def _flock_retrying(f, mode: int) -> None:
    end = time.monotonic() + RETRY_S
    while True:
        try:
            fcntl.flock(f, mode | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() >= end:
                raise
            time.sleep(0.05)


def _write_holder(f, holder: dict) -> None:
    f.seek(0)
    f.truncate()
    f.write(json.dumps(holder))
    f.flush()


def read_holder(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text() or "null")
    except (OSError, ValueError):
        return None


def _blocker(path: Path) -> dict | None:
    """Who holds `path`: its exclusive holder (named in it), else the shard jobs sharing it."""
    if path.name != LOCK or _locked(path, fcntl.LOCK_SH):
        return read_holder(path)
    return _any_part_holder(path.parent)


def _any_part_holder(state: Path) -> dict | None:
    for path in sorted(state.glob(f"{LOCK}-*-of-*")):
        if not path.name.endswith(".pid") and (holder := read_holder(path)):
            return holder
    return None


def writer(root) -> dict | None:
    """The writer of dataset folder `root` right now (its holder info, {} if unknown), or None when no
    `opacify run` / `add` holds it. Probes with non-blocking locks released at once (a writer starting
    meanwhile retries for RETRY_S)."""
    state = Path(root) / ".opacify"
    if not state.is_dir():
        return None
    for path in [state / LOCK, *sorted(state.glob(f"{LOCK}-*-of-*"))]:
        if path.name.endswith(".pid"):
            continue
        if path.with_name(path.name + ".pid").exists():  # the no-flock fallback
            holder = read_holder(path.with_name(path.name + ".pid"))
            if holder is None or is_alive(holder):
                return holder or {}
        if path.exists() and _locked(path, fcntl.LOCK_SH if path.name == LOCK else fcntl.LOCK_EX):
            return _blocker(path) or {}
    return None


def _locked(path: Path, probe: int) -> bool:
    try:
        with open(path) as f:
            fcntl.flock(f, probe | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False
