"""What to download from Poly Haven and ambientCG: their public APIs turned into `Asset`s (the files
of one HDRI or one PBR set, with the sizes and checksums the API lists).

The JSON shapes encoded here (docs/assets.md, "API shapes"):

- Poly Haven, https://api.polyhaven.com: `GET /assets?t=hdris|textures` -> `{id: {name, tags,
  categories, download_count, ...}}`; `GET /files/<id>` -> a tree `key -> resolution -> format ->
  {url, size, md5}`, where an HDRI's key is `hdri` and a texture's keys are its maps (`Diffuse`,
  `Rough`, `nor_gl`, `Displacement`, ... besides `blend`, `gltf`); map files are named
  `<id>_diff_1k.jpg`, `<id>_rough_1k.jpg`, `<id>_nor_gl_1k.jpg`, ...
- ambientCG, https://ambientcg.com/api/v2: `GET /full_json?type=Material&include=downloadData&id=A,B`
  (or `&q=words&sort=Popular&limit=N`) -> `{foundAssets: [{assetId, downloadFolders: {default:
  {downloadFiletypeCategories: {zip: {downloads: [{attribute: "1K-JPG", downloadLink, fileName,
  size}]}}}}}]}`; the zip holds `<id>_1K-JPG_Color.jpg`, `_Roughness`, `_NormalGL`, ... (no md5).
"""

from __future__ import annotations

import os
import re
import urllib.parse
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from generator.catalog.transfer import AssetRequestError, FetchError, HTTPStatusError, RemoteFile, check_url, get_json
from generator.scene.set import pbr

SOURCES = ("polyhaven", "ambientcg")
DEFAULT_API = {"polyhaven": "https://api.polyhaven.com", "ambientcg": "https://ambientcg.com/api/v2"}
API_ENV = {"polyhaven": "OPACIFY_POLYHAVEN_API", "ambientcg": "OPACIFY_AMBIENTCG_API"}
RESOLUTIONS = ("1k", "2k", "4k")
FORMATS = {  # (source, kind) -> accepted --format values, the first is the default
    ("polyhaven", "hdris"): ("hdr", "exr"),
    ("polyhaven", "textures"): ("jpg", "png", "exr"),
    ("ambientcg", "textures"): ("jpg", "png"),
}
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}$")


@dataclass(frozen=True)
class Asset:
    """One thing to fetch: an HDRI (one file) or a PBR set (map files, or one zip of them)."""

    source: str
    id: str
    kind: str  # "hdri" | "pbr"
    target: str  # file name (hdri) or folder name (pbr) under --out
    files: tuple[RemoteFile, ...]
    archive: bool = False  # files[0] is a zip of the set's maps (ambientCG)


def api_url(source: str, override: str | None = None) -> str:
    """--api-url, else $OPACIFY_<SOURCE>_API, else the public API; without a trailing slash."""
    url = override or os.environ.get(API_ENV[source]) or DEFAULT_API[source]
    where = "--api-url" if override else (f"${API_ENV[source]}" if os.environ.get(API_ENV[source]) else "API URL")
    return check_url(url, where).rstrip("/")


def choose_format(source: str, kind: str, fmt: str | None) -> str:
    allowed = FORMATS[(source, kind)]
    if fmt is None:
        return allowed[0]
    if fmt.lower() not in allowed:
        raise AssetRequestError(f"--format {fmt}: {source} {kind} come as {', '.join(allowed)}")
    return fmt.lower()


def _check_ids(ids: list[str]) -> None:
    for asset_id in ids:
        if not _ID.match(asset_id):
            raise AssetRequestError(f"asset id {asset_id!r}: letters, digits, '_' and '-' only")


def _remote(info, url_of: str) -> RemoteFile:
    """A file entry `{url, size, md5}` (Poly Haven) or `{downloadLink, fileName, size}` (ambientCG)."""
    url = info.get("url") or info.get("downloadLink") or info.get("fullDownloadPath")
    if not isinstance(url, str):
        raise FetchError(f"{url_of}: a file entry without a download URL ({str(info)[:120]})")
    check_url(url, f"{url_of}: file URL")
    name = info.get("fileName") or PurePosixPath(urllib.parse.unquote(urllib.parse.urlsplit(url).path)).name
    if not isinstance(name, str) or not _FILE_NAME.match(name):
        raise FetchError(f"{url_of}: unsafe file name {name!r} for {url}")
    size, md5 = info.get("size"), info.get("md5")
    return RemoteFile(
        url,
        name,
        size if isinstance(size, int) and size >= 0 else None,
        md5 if isinstance(md5, str) and re.fullmatch(r"[0-9a-fA-F]{32}", md5) else None,
    )


# ---------------------------------------------------------------------------------------------
# Poly Haven


def polyhaven_assets(
    api: str, kind: str, ids: list[str], query: str | None, limit: int, resolution: str, fmt: str, timeout: float
) -> list[Asset]:
    """The HDRIs (`kind` hdris) or texture sets (textures) named by `ids`, else the `limit` most
    downloaded ones matching every word of `query` (in id, name, tags or categories)."""
    _check_ids(ids)
    chosen = ids or _polyhaven_search(api, kind, query, limit, timeout)
    return [_polyhaven_asset(api, kind, asset_id, resolution, fmt, timeout) for asset_id in chosen]


def _polyhaven_search(api: str, kind: str, query: str | None, limit: int, timeout: float) -> list[str]:
    url = f"{api}/assets?t={kind}"
    listing = get_json(url, timeout)
    if not isinstance(listing, dict):
        raise FetchError(f"{url}: expected an object of asset id -> info, got {type(listing).__name__}")
    words = (query or "").lower().split()

    def text(asset_id: str, info: dict) -> str:
        fields = [asset_id, str(info.get("name", "")), *info.get("tags", []), *info.get("categories", [])]
        return " ".join(map(str, fields)).lower()

    hits = [
        i
        for i, info in listing.items()
        if _ID.match(i) and isinstance(info, dict) and all(w in text(i, info) for w in words)
    ]
    if not hits:
        raise AssetRequestError(f"no Poly Haven {kind} match {query!r} ({url})")
    downloads = {i: listing[i].get("download_count") for i in hits}
    hits.sort(key=lambda i: (-(downloads[i] if isinstance(downloads[i], int) else 0), i))
    return hits[:limit]


def _polyhaven_files(api: str, asset_id: str, timeout: float) -> tuple[str, dict]:
    url = f"{api}/files/{asset_id}"
    try:
        files = get_json(url, timeout)
    except HTTPStatusError as err:
        if err.status in (400, 404):
            raise AssetRequestError(f"Poly Haven has no asset {asset_id!r} ({url}: HTTP {err.status})") from None
        raise
    if not isinstance(files, dict):
        raise FetchError(f"{url}: expected an object of file kinds, got {type(files).__name__}")
    return url, files


def _dig(tree, *keys):
    """tree[k1][k2]... or None where a level is missing or not an object."""
    for key in keys:
        tree = tree.get(key) if isinstance(tree, dict) else None
    return tree


def _polyhaven_asset(api: str, kind: str, asset_id: str, resolution: str, fmt: str, timeout: float) -> Asset:
    url, files = _polyhaven_files(api, asset_id, timeout)
    if (kind == "hdris") != ("hdri" in files):
        other = "a texture: use --type textures" if kind == "hdris" else "an HDRI: use --type hdris"
        raise AssetRequestError(f"Poly Haven {asset_id!r} is {other} ({url})")
    if kind == "hdris":
        entry = _dig(files, "hdri", resolution, fmt)
        if not isinstance(entry, dict):
            raise AssetRequestError(
                f"Poly Haven {asset_id!r} has no {resolution} {fmt} HDRI ({url}; has: {_offers(files)})"
            )
        remote = _remote(entry, url)
        return Asset("polyhaven", asset_id, "hdri", remote.name, (remote,))
    maps = _polyhaven_maps(url, files, resolution, fmt)
    missing = [m for m in pbr.REQUIRED if m not in maps]
    if missing:
        raise AssetRequestError(
            f"Poly Haven {asset_id!r} has no {'/'.join(missing)} map at {resolution} ({url}; has: {_offers(files)})"
        )
    return Asset("polyhaven", asset_id, "pbr", f"{asset_id}_{resolution}-{fmt}", tuple(maps.values()))


def _polyhaven_maps(url: str, files: dict, resolution: str, fmt: str) -> dict[str, RemoteFile]:
    """map kind -> file: the requested format where the map has it, else another image format; an
    OpenGL normal map wins over a DirectX one. Files the PBR naming does not know (arm, blend,
    gltf, ...) are left out."""
    preference = [fmt, *(f for f in FORMATS[("polyhaven", "textures")] if f != fmt)]
    maps: dict[str, tuple[RemoteFile, str | None]] = {}
    for key in sorted(files):
        entry = next((e for f in preference if isinstance(e := _dig(files, key, resolution, f), dict)), None)
        if not isinstance(entry, dict):
            continue
        remote = _remote(entry, url)
        parsed = pbr.map_of(Path(remote.name))
        if parsed is None:
            continue
        _, kind, convention = parsed
        if kind not in maps or (convention == "gl" and maps[kind][1] != "gl"):
            maps[kind] = (remote, convention)
    return {kind: remote for kind, (remote, _) in maps.items()}


def _offers(files: dict) -> str:
    """`key resolution/format` pairs of a Poly Haven files tree, for error messages."""
    offers = sorted(
        f"{key} {res}/{fmt}"
        for key, by_res in files.items()
        if isinstance(by_res, dict)
        for res, by_fmt in by_res.items()
        if isinstance(by_fmt, dict)
        for fmt in by_fmt
    )
    return ", ".join(offers[:12]) + (" ..." if len(offers) > 12 else "") or "nothing"


# ---------------------------------------------------------------------------------------------
# ambientCG


def ambientcg_assets(
    api: str, ids: list[str], query: str | None, limit: int, resolution: str, fmt: str, timeout: float
) -> list[Asset]:
    """The materials named by `ids`, else the `limit` most popular ones matching `query`: one zip
    each, `<id>_<RES>-<FMT>.zip`, unpacked into the folder of the same name."""
    _check_ids(ids)
    params = {"type": "Material", "include": "downloadData"}
    if ids:
        params |= {"id": ",".join(ids), "limit": str(len(ids))}
    else:
        params |= {"q": query or "", "sort": "Popular", "limit": str(limit)}
    url = f"{api}/full_json?{urllib.parse.urlencode(params)}"
    data = get_json(url, timeout)
    found = data.get("foundAssets") if isinstance(data, dict) else None
    if not isinstance(found, list):
        raise FetchError(f"{url}: expected an object with a foundAssets list")
    by_id = {a["assetId"].lower(): a for a in found if isinstance(a, dict) and isinstance(a.get("assetId"), str)}
    if ids:
        missing = [i for i in ids if i.lower() not in by_id]
        if missing:
            raise AssetRequestError(f"ambientCG has no material {', '.join(map(repr, missing))} ({url})")
        chosen = [by_id[i.lower()] for i in ids]
    else:
        chosen = list(by_id.values())[:limit]
        if not chosen:
            raise AssetRequestError(f"no ambientCG material matches {query!r} ({url})")
    return [_ambientcg_asset(url, a, f"{resolution.upper()}-{fmt.upper()}") for a in chosen]


def _zip_downloads(asset: dict) -> list[dict]:
    folders = asset.get("downloadFolders") or {}
    folders = folders.values() if isinstance(folders, dict) else folders
    return [
        d
        for folder in folders
        if isinstance(folder, dict)
        for d in ((folder.get("downloadFiletypeCategories") or {}).get("zip") or {}).get("downloads") or []
        if isinstance(d, dict)
    ]


def _ambientcg_asset(url: str, asset: dict, attribute: str) -> Asset:
    asset_id = asset["assetId"]
    if not _ID.match(asset_id):
        raise FetchError(f"{url}: unsafe asset id {asset_id!r}")
    downloads = _zip_downloads(asset)
    entry = next((d for d in downloads if str(d.get("attribute", "")).upper() == attribute), None)
    if entry is None:
        offers = ", ".join(sorted(str(d.get("attribute")) for d in downloads)) or "no zip downloads"
        raise AssetRequestError(f"ambientCG {asset_id!r} has no {attribute} zip ({url}; has: {offers})")
    remote = _remote(entry, url)
    if not remote.name.lower().endswith(".zip"):
        raise FetchError(f"{url}: {asset_id} {attribute}: expected a .zip download, got {remote.name!r}")
    return Asset("ambientcg", asset_id, "pbr", remote.name[: -len(".zip")], (remote,), archive=True)


def plan(
    source: str,
    kind: str,
    ids: list[str],
    query: str | None,
    limit: int,
    resolution: str,
    fmt: str | None,
    api: str | None = None,
    timeout: float = 30.0,
) -> list[Asset]:
    """The assets `opacify assets fetch` would write: checks the request, then asks the API."""
    if source == "ambientcg" and kind != "textures":
        raise AssetRequestError("ambientcg: only PBR sets (--type textures); HDRIs come from polyhaven")
    if bool(ids) == bool(query):
        raise AssetRequestError("give asset ids or --query (with --limit), not both and not neither")
    if resolution not in RESOLUTIONS:
        raise AssetRequestError(f"--resolution {resolution}: one of {', '.join(RESOLUTIONS)}")
    if limit < 1:
        raise AssetRequestError(f"--limit {limit}: at least 1")
    fmt, base = choose_format(source, kind, fmt), api_url(source, api)
    if source == "polyhaven":
        return polyhaven_assets(base, kind, ids, query, limit, resolution, fmt, timeout)
    return ambientcg_assets(base, ids, query, limit, resolution, fmt, timeout)
