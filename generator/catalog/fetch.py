"""Writing fetched assets into a folder recipes name (`environment.folders` for HDRIs,
`surfaces.pbr_folders` for PBR sets) so that the folder never holds a half-written asset.

Everything in flight lives in a staging folder beside OUT, `.<OUT name>.partial/`, which no recipe
scans: `<file>.part` downloads (resumed from there), PBR sets being assembled, zips being unpacked.
An asset enters OUT in one rename once all of it is verified: an HDRI file, or a set folder with
a `.opacify-fetch.json` record (each file's size and md5) that lets a re-run skip it.

Verified is more than the API's size and md5, which describe whatever the server holds: every image
file is decoded first (an HTML page saved as `.hdr` is refused), and a zip is unpacked only within
the caps below, checked on its central directory and again on the bytes it really yields. A refused
asset is deleted from the staging folder, so nothing of it is left behind.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from generator.catalog.sources import Asset
from generator.catalog.transfer import (
    CHUNK,
    AssetRefused,
    AssetRequestError,
    FetchError,
    RemoteFile,
    download,
    file_md5,
    is_complete,
)
from generator.image_codecs import read_image_file
from generator.scene.set import pbr

RECORD = ".opacify-fetch.json"
# Unpack caps (docs/assets.md). Image maps barely compress: a 4K-PNG ambientCG set unpacks to a few
# hundred MB, about its zip's size. A zip of zeros unpacks 1000:1.
MAX_UNPACKED_BYTES = 2 << 30  # a set's maps, whatever the listing says; fetch(max_unpacked=) lowers it
UNPACKED_PER_ZIP_BYTE = 20  # a set's maps, at most this many times the zip's listed size
MAX_MEMBER_RATIO = 100  # one map's unpacked size over its compressed size ...
RATIO_FLOOR = 1 << 20  # ... for maps of at least this size: a small flat map compresses well, harmlessly


@dataclass(frozen=True)
class Fetched:
    asset: Asset
    path: Path  # the file or folder in OUT
    status: str  # "fetched" | "complete" (already there and verified)


def staging_dir(out: Path) -> Path:
    out = Path(out).resolve()
    return out.parent / f".{out.name}.partial"


def fetch(
    assets: list[Asset],
    out: Path,
    timeout: float = 30.0,
    on_done: Callable[[Fetched], None] | None = None,
    on_bytes: Callable[[int], None] | None = None,
    max_unpacked: int | None = None,
) -> list[Fetched]:
    """Install each asset into `out` (created); stops at the first FetchError, keeping what is done
    and the partial downloads for a resume. `max_unpacked`: the absolute cap on a zip's unpacked
    maps, MAX_UNPACKED_BYTES unless given."""
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise AssetRequestError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(out)
    results = []
    try:
        cap = MAX_UNPACKED_BYTES if max_unpacked is None else max_unpacked
        for asset in assets:
            if asset.kind == "hdri":
                results.append(_install_file(asset, out, stage, timeout, on_bytes))
            else:
                results.append(_install_set(asset, out, stage, timeout, on_bytes, cap))
            if on_done is not None:
                on_done(results[-1])
    finally:
        _prune(stage)
    return results


def _install_file(asset: Asset, out: Path, stage: Path, timeout: float, on_bytes) -> Fetched:
    """Verified under its own name in the staging folder (the decoder goes by the extension), then
    renamed into OUT."""
    (remote,) = asset.files
    final = out / asset.target
    if is_complete(final, remote):
        return Fetched(asset, final, "complete")
    staged = stage / remote.name
    download(remote, stage / f"{remote.name}.part", staged, timeout, on_bytes)
    try:
        _refuse_undecodable(asset, [(staged, remote.url)])
    except AssetRefused:
        staged.unlink(missing_ok=True)
        raise
    os.replace(staged, final)
    return Fetched(asset, final, "fetched")


def _install_set(asset: Asset, out: Path, stage: Path, timeout: float, on_bytes, max_unpacked: int) -> Fetched:
    final = out / asset.target
    if final.exists():
        if _record_matches(final, asset):
            return Fetched(asset, final, "complete")
        raise AssetRequestError(
            f"{final} exists but is not a complete download of {asset.source} {asset.id}: "
            "remove it (or choose another --out) and run again"
        )
    folder = stage / asset.target
    if asset.archive:
        _unpack(asset, stage, folder, timeout, on_bytes, max_unpacked)
    else:
        for remote in asset.files:  # maps already complete in the staging folder are kept
            download(remote, folder / f"{remote.name}.part", folder / remote.name, timeout, on_bytes)
    urls = {remote.name: remote.url for remote in asset.files}
    try:
        _check_set(asset, folder)
        _refuse_undecodable(asset, [(p, urls.get(p.name, asset.files[0].url)) for p in _maps(folder)])
    except FetchError:  # these bytes will not become a set: a re-run fetches afresh
        shutil.rmtree(folder, ignore_errors=True)
        raise
    _write_record(asset, folder)
    os.replace(folder, final)
    return Fetched(asset, final, "fetched")


def _unpack(asset: Asset, stage: Path, folder: Path, timeout: float, on_bytes, max_unpacked: int) -> None:
    """Download the set's zip into the staging folder, unpack its maps into `folder`, drop the zip
    (also when it is refused: the same bytes would be refused again)."""
    (remote,) = asset.files
    archive = stage / remote.name
    download(remote, stage / f"{remote.name}.part", archive, timeout, on_bytes)
    shutil.rmtree(folder, ignore_errors=True)  # an unpack cut short earlier
    folder.mkdir(parents=True)
    try:
        _extract_maps(asset, archive, folder, max_unpacked)
    except BaseException as err:
        shutil.rmtree(folder, ignore_errors=True)
        if isinstance(err, FetchError):
            archive.unlink(missing_ok=True)
        raise
    archive.unlink()


def _extract_maps(asset: Asset, archive: Path, folder: Path, max_unpacked: int) -> None:
    """The image members the PBR naming knows (colour, roughness, normal, ...), flat in `folder`;
    previews, .mtlx and .usdc are left out. The caps are checked on the central directory before
    anything is written, then on the bytes each member yields (a directory can lie); zipfile
    checks each member's CRC while reading."""
    (remote,) = asset.files
    try:
        with zipfile.ZipFile(archive) as zf:
            members = [i for i in zf.infolist() if not i.is_dir() and pbr.map_of(Path(_member_name(i))) is not None]
            cap, why = _unpack_cap(remote, archive, max_unpacked)
            _check_directory(asset, members, cap, why)
            for info in members:
                cap -= _copy_member(asset, zf, info, folder / _member_name(info), cap, why)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, zlib.error, NotImplementedError) as err:
        raise FetchError(f"{remote.url}: the zip is damaged ({err}); it was deleted, run again") from None


def _member_name(info: zipfile.ZipInfo) -> str:
    return PurePosixPath(info.filename).name


def _unpack_cap(remote: RemoteFile, archive: Path, max_unpacked: int) -> tuple[int, str]:
    """(bytes a set's maps may unpack to, why): UNPACKED_PER_ZIP_BYTE x the listed zip size (the
    downloaded size where the API lists none), never over `max_unpacked`."""
    listed = remote.size if remote.size is not None else archive.stat().st_size
    by_size = UNPACKED_PER_ZIP_BYTE * listed
    if by_size < max_unpacked:
        return by_size, f"{UNPACKED_PER_ZIP_BYTE}x the zip's listed size"
    return max_unpacked, "the absolute cap"


def _check_directory(asset: Asset, members: list[zipfile.ZipInfo], cap: int, why: str) -> None:
    for info in members:
        if info.flag_bits & 0x1:  # zipfile would raise a bare RuntimeError asking for a password
            raise _refused(asset, f"{_member_name(info)} is encrypted")
        if info.file_size >= RATIO_FLOOR and info.file_size > MAX_MEMBER_RATIO * info.compress_size:
            ratio = info.file_size / max(info.compress_size, 1)
            raise _refused(
                asset,
                f"{_member_name(info)} expands {ratio:.0f}:1 ({info.compress_size} to {info.file_size} bytes), "
                f"over the cap of {MAX_MEMBER_RATIO}:1 per map",
            )
    total = sum(info.file_size for info in members)
    if total > cap:
        raise _refused(asset, f"its maps unpack to {_size(total)}, over the cap of {_size(cap)}, {why}")


def _copy_member(asset: Asset, zf: zipfile.ZipFile, info: zipfile.ZipInfo, dst: Path, budget: int, why: str) -> int:
    """Unpack one member into `dst`, counting: never more than the directory states for it nor
    than `budget`. The bytes written."""
    done = 0
    with zf.open(info) as src, open(dst, "wb") as out:
        while block := src.read(CHUNK):
            done += len(block)
            if done > info.file_size:
                raise _refused(asset, f"{dst.name} unpacks past the {info.file_size} bytes the zip's directory states")
            if done > budget:
                raise _refused(asset, f"its maps unpack past the cap of {_size(budget)}, {why}")
            out.write(block)
    return done


def _refuse_undecodable(asset: Asset, files: list[tuple[Path, str]]) -> None:
    """Decode each (file, its URL) as `opacify assets check` does: a size and md5 that match the
    listing prove only that the server sent what it describes, which may be an HTML page."""
    for path, url in files:
        try:
            read_image_file(path)
        except ValueError as err:
            raise _refused(asset, f"{path.name} {err}", url) from None


def _refused(asset: Asset, why: str, url: str | None = None) -> AssetRefused:
    return AssetRefused(
        f"{url or asset.files[0].url}: {asset.source} {asset.id} refused: {why}; nothing of it was installed"
    )


def _size(n: int) -> str:
    """Exact, for sizes compared with a cap; with a readable unit."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit} ({n} bytes)"
    return f"{n} bytes"


def _check_set(asset: Asset, folder: Path) -> None:
    sets, problems = pbr.find_sets(folder)
    if not sets:
        detail = "; ".join(line.rsplit(": ", 1)[-1] for line in problems)
        raise FetchError(f"{asset.files[0].url}: {asset.source} {asset.id} is not a complete PBR set ({detail})")


def _maps(folder: Path) -> list[Path]:
    """The map files of a staged set folder, what its record lists (no stale .part)."""
    return [p for p in sorted(folder.iterdir()) if p.is_file() and pbr.map_of(p) is not None]


def _write_record(asset: Asset, folder: Path) -> None:
    files = {p.name: {"size": p.stat().st_size, "md5": file_md5(p)} for p in _maps(folder)}
    record = {"source": asset.source, "id": asset.id, "urls": [f.url for f in asset.files], "files": files}
    (folder / RECORD).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")


def _record_matches(folder: Path, asset: Asset) -> bool:
    """`folder` is this asset as an earlier fetch wrote it: the record names it and every file it
    lists still has its size and md5."""
    try:
        record = json.loads((folder / RECORD).read_text(encoding="utf-8"))
        files = record["files"]
        if (record["source"], record["id"]) != (asset.source, asset.id) or not files:
            return False
        return all(
            is_complete(folder / name, RemoteFile("", name, entry["size"], entry["md5"]))
            for name, entry in files.items()
        )
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _prune(stage: Path) -> None:
    """Remove the empty folders of the staging area (and it, when empty); partial downloads stay."""
    for folder in [*sorted((p for p in stage.rglob("*") if p.is_dir()), reverse=True), stage]:
        try:
            folder.rmdir()
        except OSError:  # missing, or holding partial downloads to resume
            pass
