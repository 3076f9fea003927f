"""The HDR pool: HDRIs the bpy package ships, procedural HDRs synthesized here, user folders,
and the portable references a scene description stores for them (so a dataset can move to another machine):

    blender:studiolights/world/sunset.exr   a file of the bpy package's datafiles (+ its sha256)
    environments/<hash>.exr                 a file inside the dataset (procedural HDRs, copies of user HDRIs)

`resolve_environment` turns a stored reference into a file on the reading machine.
Nothing here imports bpy: the bpy package's data folder is found from its install location.
"""

from __future__ import annotations

import colorsys
import hashlib
import importlib.util
import json
import os
import shutil
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from generator.image_codecs import read_image_file, write_exr
from generator.storage import asset_path

HDR_EXTENSIONS = (".hdr", ".exr")
CATALOG = "blender:"  # prefix of references into the bpy package's datafiles folder
_LEGACY_CATALOG = "/datafiles/"  # absolute studio-light paths stored by datasets written before the catalog


class EnvironmentAssetError(FileNotFoundError):
    """A stored environment reference that this machine cannot honour: the asset is missing, its
    content differs from the stored sha256, or the reference is not a safe dataset path."""


def blender_datafiles() -> tuple[Path, ...]:
    """The `datafiles` folders of the installed bpy package (bpy/<version>/datafiles), found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return ()
    return tuple(
        sorted(d for root in spec.submodule_search_locations for d in Path(root).glob("*/datafiles") if d.is_dir())
    )


@lru_cache(maxsize=1)
def blender_hdris() -> tuple[Path, ...]:
    """The equirectangular studio-light HDRIs inside the installed bpy package (sorted by name:
    the draw order, so a seed picks the same map on every machine)."""
    found = [p for d in blender_datafiles() for p in d.glob("studiolights/world/*.exr")]
    return tuple(sorted(found, key=lambda p: p.name))


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes, computed once per (path, size, mtime)."""
    st = os.stat(path)
    return _sha256(str(path), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=256)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def catalog_reference(path: Path) -> str:
    """`blender:studiolights/world/<name>` for a studio light of `blender_hdris()` (machine-independent)."""
    path = Path(path)
    return CATALOG + path.relative_to(path.parents[2]).as_posix()  # parents: world, studiolights, datafiles


def user_copy_name(path: Path) -> str:
    """Content name of a user HDRI's copy in DIR/environments/: identical bytes give the identical name."""
    return file_sha256(path)[:16] + Path(path).suffix.lower()


def copy_user_hdri(path: Path, folder: Path) -> Path:
    """Copy a user HDRI into `folder` once (content-named, atomically: concurrent workers may race), return the copy."""
    target = Path(folder) / user_copy_name(path)
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        try:
            shutil.copyfile(Path(path).resolve(), tmp)
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
    return target


def resolve_environment(env, root: Path) -> Path:
    """The local file of a stored environment reference (`scene.EnvironmentMap`), checked against its
    sha256: a `blender:` name in this machine's bpy datafiles, anything else under the dataset `root`.
    Raises EnvironmentAssetError naming the reference when it cannot be honoured."""
    ref = env.path
    if env.source == "scene":
        raise EnvironmentAssetError(
            f"environment {env.name!r}: source 'scene' is the user's own Blender world, it has no file to render from"
        )
    if Path(ref).is_absolute() and _LEGACY_CATALOG + "studiolights/" in ref:  # a bpy path from an older dataset
        ref = CATALOG + ref.split(_LEGACY_CATALOG, 1)[1]
    path = _catalog_file(ref) if ref.startswith(CATALOG) else _dataset_file(root, ref)
    if env.sha256 and file_sha256(path) != env.sha256:
        raise EnvironmentAssetError(
            f"environment {ref}: {path} has different content (sha256 "
            f"{file_sha256(path)[:16]}..., the dataset expects {env.sha256[:16]}...)"
        )
    return path


def _catalog_file(ref: str) -> Path:
    roots = blender_datafiles()
    if not roots:
        raise EnvironmentAssetError(
            f"environment {ref}: the bpy package is not installed on this machine, "
            "so its datafiles folder cannot be found (pip install bpy)"
        )
    rel = ref[len(CATALOG) :]
    for root in roots:
        try:
            path = asset_path(root, rel)
        except ValueError as err:
            raise EnvironmentAssetError(f"environment {ref}: {err}") from None
        if path.is_file():
            return path
    raise EnvironmentAssetError(
        f"environment {ref}: {rel} is not in the bpy package's datafiles ({', '.join(map(str, roots))})"
    )


def _dataset_file(root: Path, ref: str) -> Path:
    try:
        path = asset_path(root, ref)
    except ValueError as err:
        raise EnvironmentAssetError(f"environment {ref}: {err}") from None
    if not path.is_file():
        raise EnvironmentAssetError(
            f"environment {ref}: {path} is missing (copy the dataset with its environments/ folder)"
        )
    return path


def folder_hdris(folders) -> tuple[Path, ...]:
    """The usable HDRIs of the recipe's `environment.folders` (sorted): each .hdr/.exr file that is a
    regular file inside its folder (a link is followed only while it stays there) and decodes. Every
    file left out warns once, naming it and why."""
    usable, skipped = _scan_hdris(tuple(Path(f) for f in folders))
    for path, reason in skipped:
        warnings.warn(f"environment.folders: skipped {path}: {reason}", RuntimeWarning, stacklevel=2)
    return usable


def skipped_hdris(folders) -> tuple[tuple[Path, str], ...]:
    """The (file, reason) pairs `folder_hdris` leaves out."""
    return _scan_hdris(tuple(Path(f) for f in folders))[1]


@lru_cache(maxsize=16)
def _scan_hdris(folders: tuple[Path, ...]) -> tuple[tuple[Path, ...], tuple[tuple[Path, str], ...]]:
    usable, skipped = [], []
    for folder in folders:
        inside = folder.resolve()
        for path in sorted(p for p in folder.rglob("*") if p.suffix.lower() in HDR_EXTENSIONS):
            reason = _unusable_hdri(path, inside)
            if reason is None:
                usable.append(path)
            else:
                skipped.append((path, reason))
    return tuple(sorted(usable)), tuple(skipped)


def _unusable_hdri(path: Path, folder: Path) -> str | None:
    """Why `path` cannot light a scene (None: it can)."""
    real = path.resolve()
    if real != folder and folder not in real.parents:
        return f"a link to {real}, outside the folder {folder}"
    if not real.is_file():
        return "not a regular file"
    st = real.stat()
    return _decode_problem(str(real), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=256)
def _decode_problem(path: str, size: int, mtime_ns: int) -> str | None:
    if size == 0:
        return "empty file"
    try:
        image = read_image_file(path)
    except ValueError as err:
        return str(err)
    if image.ndim < 2 or min(image.shape[:2]) < 1:
        return "holds no pixels"
    return None


def sample_procedural_params(rng: np.random.Generator) -> dict:
    """Parameters of a sky + sun + softboxes environment (all plain floats)."""
    hue = float(rng.uniform(0.5, 0.7))
    return {
        "zenith": list(colorsys.hsv_to_rgb(hue, float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.3, 1.0)))),
        "horizon": list(colorsys.hsv_to_rgb(hue, float(rng.uniform(0.0, 0.3)), float(rng.uniform(0.6, 1.2)))),
        "ground": list(
            colorsys.hsv_to_rgb(float(rng.uniform(0, 1)), float(rng.uniform(0, 0.4)), float(rng.uniform(0.1, 0.5)))
        ),
        "sun_azimuth": float(rng.uniform(0, 2 * np.pi)),
        "sun_elevation": float(rng.uniform(0.15, 1.3)),
        "sun_intensity": float(rng.uniform(0, 300)),
        "sun_size": float(rng.uniform(0.02, 0.06)),
        "softboxes": [
            {
                "azimuth": float(rng.uniform(0, 2 * np.pi)),
                "elevation": float(rng.uniform(0.1, 1.2)),
                "width": float(rng.uniform(0.1, 0.5)),
                "height": float(rng.uniform(0.1, 0.4)),
                "intensity": float(rng.uniform(2, 20)),
            }
            for _ in range(int(rng.integers(0, 4)))
        ],
    }


def procedural_hdr(params: dict, width: int = 512) -> np.ndarray:
    """Equirectangular float32 image (width/2, width, 3), a pure function of `params`.

    Layout matches Blender's Environment Texture: column u -> azimuth, row 0 = zenith.
    """
    h = width // 2
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(h) + 0.5) / h
    phi = (u - 0.5) * 2 * np.pi  # azimuth, Blender: u=0.5 looks along -Y... only relative angles matter
    theta = (0.5 - v) * np.pi  # elevation, +pi/2 at the top row
    az, el = np.meshgrid(phi, theta)
    zen, hor, gnd = (np.asarray(params[k], np.float32) for k in ("zenith", "horizon", "ground"))
    t = np.clip(el / (np.pi / 2), 0, 1)[..., None] ** 0.5
    sky = hor * (1 - t) + zen * t
    img = np.where(el[..., None] >= 0, sky, gnd * np.clip(1 + el[..., None], 0.3, 1))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)

    def toward(azimuth, elevation):
        d = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        return np.arccos(np.clip(dirs @ d, -1, 1))

    angle = toward(params["sun_azimuth"], params["sun_elevation"])
    sun = params["sun_intensity"] * np.exp(-0.5 * (angle / params["sun_size"]) ** 2)
    img = img + sun[..., None] * np.array([1.0, 0.95, 0.85])
    for box in params["softboxes"]:
        daz = np.angle(np.exp(1j * (az - box["azimuth"])))
        inside = (np.abs(daz) < box["width"]) & (np.abs(el - box["elevation"]) < box["height"])
        img = img + inside[..., None] * box["intensity"]
    return img.astype(np.float32)


def procedural_name(params: dict) -> str:
    """Content name of a procedural HDR: identical params give the identical file."""
    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    return f"{digest}.exr"


def materialize_procedural(params: dict, folder: Path, width: int = 512) -> Path:
    """Write the procedural HDR into `folder` once (content-named), return its path."""
    path = Path(folder) / procedural_name(params)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, {"RGB": procedural_hdr(params, width)})
    return path
