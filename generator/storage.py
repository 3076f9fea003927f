"""What can go wrong with a dataset folder, in the bottom layer so that every stage names it alike:
its own files malformed or hostile (`DatasetError`), the storage failing under it (`StorageError`,
`DISK_ERRNOS`), and `asset_path`, the one guard on a path read from a dataset (meta.json, the
manifest): it never leaves the dataset folder.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath


class DatasetError(ValueError):
    """A dataset's own files are malformed or hostile (bad JSON, unsafe key or path, recipe mismatch)."""


DISK_ERRNOS = {28, 122, 30, 5}  # ENOSPC, EDQUOT, EROFS, EIO: the storage, not the sample, is at fault


class StorageError(OSError):
    """Writing to the dataset folder failed (disk full, quota, read-only, I/O error).

    Not a sample failure: the run stops, finished and staged samples are kept, and running the
    same command again after freeing space resumes where it stopped."""

    def __init__(self, path, what: str, cause: OSError):
        self.path = str(path)
        super().__init__(
            getattr(cause, "errno", None) or 0,
            f"{what}: writing {path} failed: {cause.strerror or cause}; finished samples are kept "
            "- free space (or fix the target) and run the same command again to resume",
        )

    def __reduce__(self):  # picklable across process pools and Ray
        return (_storage_error, (self.errno, self.strerror, self.path))


def _storage_error(errno_, message, path):
    err = StorageError.__new__(StorageError)
    OSError.__init__(err, errno_, message)
    err.path = path
    return err


def asset_path(root, rel) -> Path:
    """`rel`, a path read from a dataset (meta.json, manifest), as a file under `root`. A dataset must not
    reach outside itself: absolute paths, `..` and paths that escape `root` through symlinks raise
    DatasetError (a ValueError)."""
    text = str(rel)
    posix = PurePosixPath(text.replace("\\", "/"))
    if not text or posix.is_absolute() or PureWindowsPath(text).drive or ".." in posix.parts:
        raise DatasetError(
            f"{text!r} is not a dataset path: allowed are relative paths inside the dataset folder, without '..'"
        )
    path = Path(root) / posix
    if not path.resolve().is_relative_to(Path(root).resolve()):
        raise DatasetError(f"{text!r} is not a dataset path: it leaves the dataset folder through a symlink")
    return path
