"""HTTP for `opacify assets fetch`, standard library only: JSON requests and resumable, verified file
downloads. A download goes to `<name>.part`, resumes with a Range request when that file exists,
is checked against the size and md5 the API lists, and only then is renamed to its final name:
a file under its final name is always complete. Every failure is one line naming the URL."""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import re
import socket
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from generator import __version__

# Poly Haven's API terms ask every client for its own User-Agent
USER_AGENT = f"opacify/{__version__} (opacify assets fetch)"
CHUNK = 1 << 20
MAX_JSON_BYTES = 256 << 20  # the whole Poly Haven texture listing is a few MB
_CONTENT_RANGE = re.compile(r"bytes (\d+)-(\d+)/(\d+|\*)")


class FetchError(Exception):
    """The network, the server or the transfer failed (unreachable, HTTP error, size or md5
    mismatch); retrying may help. The message names the URL. `opacify assets fetch` exits 4."""


class AssetRefused(FetchError):
    """What the server sent is not a usable asset: a zip over the unpack caps (a decompression
    bomb), a file that does not decode as its extension says. It was deleted and nothing of that
    asset was installed; a re-run fetches the same bytes. Exits 4 like any FetchError."""


class HTTPStatusError(FetchError):
    def __init__(self, url: str, status: int, reason: str):
        super().__init__(f"{url}: HTTP {status} {reason}".rstrip())
        self.url, self.status = url, status


class AssetRequestError(ValueError):
    """What was asked for does not exist or cannot be honoured (unknown asset id, no such resolution
    or format, a bad --api-url or --out). `opacify assets fetch` exits 2."""


@dataclass(frozen=True)
class RemoteFile:
    url: str
    name: str  # file name under the asset's folder
    size: int | None = None  # bytes, when the API lists it
    md5: str | None = None  # hex digest, when the API lists it


def check_url(url: str, what: str) -> str:
    if not re.match(r"^https?://[^/\s]+", url or ""):
        raise AssetRequestError(f"{what} {url!r} is not an http(s) URL")
    return url


def _reason(err: BaseException) -> str:
    reason = getattr(err, "reason", err)
    if isinstance(reason, socket.gaierror):
        return f"cannot resolve the host name ({reason.strerror or reason}): no network or DNS?"
    if isinstance(reason, ConnectionRefusedError):
        return "connection refused: is the server up, is the URL right?"
    if isinstance(reason, TimeoutError | socket.timeout):
        return "timed out: no network, or the server does not answer"
    if isinstance(reason, OSError) and reason.strerror:
        return f"cannot connect ({reason.strerror})"
    return f"cannot connect ({type(reason).__name__}: {reason})"


def open_url(url: str, timeout: float, headers: dict | None = None):
    """The response to a GET; FetchError naming the URL for network failures and HTTP errors."""
    request = urllib.request.Request(url, headers={"User-Agent": USER_AGENT, **(headers or {})})  # noqa: S310 - as below
    try:
        return urllib.request.urlopen(request, timeout=timeout)  # noqa: S310 - check_url allows http(s) only
    except urllib.error.HTTPError as err:
        err.close()
        raise HTTPStatusError(url, err.code, err.reason or "") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException) as err:
        raise FetchError(f"{url}: {_reason(err)}") from None


def get_json(url: str, timeout: float) -> Any:
    with open_url(url, timeout) as response:
        try:
            data = response.read(MAX_JSON_BYTES + 1)
        except (OSError, http.client.HTTPException) as err:
            raise FetchError(f"{url}: connection lost while reading the answer ({_reason(err)})") from None
    if len(data) > MAX_JSON_BYTES:
        raise FetchError(f"{url}: answer larger than {MAX_JSON_BYTES} bytes, not an asset listing")
    try:
        return json.loads(data)
    except ValueError:
        raise FetchError(f"{url}: the answer is not JSON ({data[:60]!r}...)") from None


def file_md5(path: Path) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def is_complete(path: Path, remote: RemoteFile) -> bool:
    """`path` holds exactly the remote file (its size and md5, as far as the API lists them)."""
    if not path.is_file():
        return False
    if remote.size is not None and path.stat().st_size != remote.size:
        return False
    return remote.md5 is None or file_md5(path) == remote.md5.lower()


def download(remote: RemoteFile, part: Path, final: Path, timeout: float, on_bytes: Callable | None = None) -> bool:
    """Fetch `remote` into `final` through `part` (resumed when it exists); False when `final` was
    already complete. A size or md5 mismatch deletes the part and raises FetchError."""
    if is_complete(final, remote):
        return False
    part.parent.mkdir(parents=True, exist_ok=True)
    _transfer(remote, part, timeout, on_bytes)
    _verify(remote, part)
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(part, final)
    return True


def _transfer(remote: RemoteFile, part: Path, timeout: float, on_bytes: Callable | None) -> None:
    have = part.stat().st_size if part.exists() else 0
    if remote.size is not None and have > remote.size:  # not a prefix of this file
        part.unlink()
        have = 0
    if remote.size is not None and have == remote.size:  # complete .part of an earlier run: verify it
        return
    try:
        response = open_url(remote.url, timeout, {"Range": f"bytes={have}-"} if have else None)
    except HTTPStatusError as err:
        if err.status != 416 or not have:
            raise
        part.unlink()  # the server refuses our offset: start over
        have, response = 0, open_url(remote.url, timeout)
    with response:
        start = _resume_offset(response, have)
        _stream(response, remote, part, start, on_bytes)


def _resume_offset(response, have: int) -> int:
    """Where the body starts in the file: `have` for a 206 that continues our part, else 0 (a server
    that ignores Range sends the whole file with 200)."""
    if response.status != 206:
        return 0
    match = _CONTENT_RANGE.match(response.headers.get("Content-Range", ""))
    if match is None or int(match[1]) != have:
        raise FetchError(f"{response.url}: the server answered a resume with the wrong range ({match and match[0]})")
    return have


def _stream(response, remote: RemoteFile, part: Path, start: int, on_bytes: Callable | None) -> None:
    length = response.headers.get("Content-Length")
    total = remote.size if remote.size is not None else (start + int(length) if length and length.isdigit() else None)
    done = start
    with open(part, "r+b" if start else "wb") as f:
        f.seek(start)
        f.truncate()
        while total is None or done <= total:  # more than the API lists: _verify reports it
            try:
                block = response.read(CHUNK)
            except (OSError, http.client.HTTPException) as err:  # the network; a failed write is a disk error
                raise _cut(remote, part, done, _reason(err)) from None
            if not block:
                break
            f.write(block)
            done += len(block)
            if on_bytes is not None:
                on_bytes(len(block))
        f.flush()
        os.fsync(f.fileno())
    if total is not None and done < total:  # http.client ends a body cut short without an error
        raise _cut(remote, part, done, f"closed by the server, {total} bytes expected")


def _cut(remote: RemoteFile, part: Path, done: int, why: str) -> FetchError:
    return FetchError(
        f"{remote.url}: connection lost after {done} bytes ({why}); the partial download {part} "
        "is kept: run the same command again to resume"
    )


def _verify(remote: RemoteFile, part: Path) -> None:
    size = part.stat().st_size
    if remote.size is not None and size != remote.size:
        part.unlink()
        raise FetchError(
            f"{remote.url}: received {size} bytes, the API lists {remote.size}; the download was deleted, run again"
        )
    if remote.md5 is not None:
        got = file_md5(part)
        if got != remote.md5.lower():
            part.unlink()
            raise FetchError(
                f"{remote.url}: md5 {got} differs from the API's {remote.md5}; the download was deleted "
                "(run again; if it repeats, the server's file and its listing disagree)"
            )
