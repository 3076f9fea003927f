"""`opacify assets check FOLDER`: what is wrong with a user asset folder, one problem per line, each
naming its file. Meshes go through the loader recipes use (generator.scene.objects.meshes), HDRIs and PBR
maps are decoded, PBR sets are grouped by the shared naming rules (generator.scene.set.pbr).

Severities: `error` (the asset cannot be used: it is skipped or the recipe fails), `warning`
(usable, but probably not what was meant), `info` (usable after the loader's own repair).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from generator.image_codecs import read_image_file
from generator.scene.objects import meshes
from generator.scene.set import pbr
from generator.scene.set.environments import HDR_EXTENSIONS

# metres: a user mesh's largest extent outside this range is probably in another unit. The loader
# rescales every user mesh to transparent.height anyway, so this is a warning, not an error.
MIN_EXTENT, MAX_EXTENT = 0.005, 5.0
FLAT_RATIO = 1e-3  # smallest / largest extent below this: a sheet without volume


@dataclass(frozen=True)
class Problem:
    severity: str  # "error" | "warning" | "info"
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Inventory:
    """The asset files of a folder, by kind (sorted: the same order on every machine)."""

    meshes: tuple[Path, ...]
    hdris: tuple[Path, ...]
    pbr_maps: tuple[Path, ...]


def scan(folder: Path) -> Inventory:
    files = sorted(p for p in Path(folder).rglob("*") if p.is_file())
    maps = tuple(p for p in files if pbr.map_of(p) is not None)  # an .exr normal map is no HDRI
    return Inventory(
        meshes=tuple(p for p in files if p.suffix.lower() in meshes.MESH_EXTENSIONS),
        hdris=tuple(p for p in files if p.suffix.lower() in HDR_EXTENSIONS and p not in maps),
        pbr_maps=maps,
    )


def check(folder: Path) -> list[Problem]:
    """Every problem of the meshes, HDRIs and PBR sets under `folder` (recursively). A missing
    folder, or one without any asset file, is a problem too."""
    folder = Path(folder)
    if not folder.is_dir():
        return [Problem("error", str(folder), "does not exist" if not folder.exists() else "is not a folder")]
    found = scan(folder)
    if not (found.meshes or found.hdris or found.pbr_maps):
        return [
            Problem(
                "error",
                str(folder),
                f"no asset files: no mesh ({', '.join(meshes.MESH_EXTENSIONS)}), HDRI (.hdr, .exr) "
                "or PBR map (*_Color, *_Roughness, *_NormalGL, ...)",
            )
        ]
    problems = [p for path in found.meshes for p in mesh_problems(path)]
    problems += [p for path in found.hdris for p in hdri_problems(path)]
    if found.pbr_maps:
        problems += pbr_problems(folder)
    return problems


# ---------------------------------------------------------------------------------------------
# meshes


def mesh_problems(path: Path) -> list[Problem]:
    """Loads like a recipe's user mesh? Closed (as stored, or after the loader's cleaning)? A sane size?"""
    try:
        raw = meshes.read_mesh_file(path)  # the file as stored: its units and its own topology
        cleaned = meshes.load_user_mesh(path, float(raw.extents.max()) or 1.0)  # the loader, scale kept
    except meshes.MeshError as err:
        return [Problem("error", str(path), err.reason)]
    return _closure(path, raw, cleaned) + _scale(path, raw.extents)


def _open_edges(mesh: trimesh.Trimesh) -> int:
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def _closure(path: Path, raw: trimesh.Trimesh, cleaned: trimesh.Trimesh) -> list[Problem]:
    if raw.is_watertight:
        return []
    if cleaned.is_watertight:
        return [
            Problem(
                "info",
                str(path),
                f"not watertight as stored ({_open_edges(raw)} open edges); repaired on load "
                "(duplicate vertices merged): closed",
            )
        ]
    return [
        Problem(
            "warning",
            str(path),
            f"not watertight, even after the loader's repair ({_open_edges(cleaned)} open edges): glass renders "
            "as a single refracting sheet, not a wall with thickness",
        )
    ]


def _scale(path: Path, extents: np.ndarray) -> list[Problem]:
    largest, smallest = float(extents.max()), float(extents.min())
    problems = []
    if not MIN_EXTENT <= largest <= MAX_EXTENT:
        unit = " (looks like millimetres)" if 1e3 * MIN_EXTENT <= largest <= 1e3 * MAX_EXTENT else ""
        problems.append(
            Problem(
                "warning",
                str(path),
                f"largest extent {largest:g} units is outside {MIN_EXTENT:g}..{MAX_EXTENT:g} m{unit}; "
                "recipes rescale it to transparent.height, other tools may not",
            )
        )
    if smallest < FLAT_RATIO * largest:
        problems.append(
            Problem("warning", str(path), f"flat: extents {np.round(extents, 6).tolist()}, no volume to refract")
        )
    return problems


# ---------------------------------------------------------------------------------------------
# images


def hdri_problems(path: Path) -> list[Problem]:
    """Decodes? Equirectangular (2:1)? Finite?"""
    try:
        image = read_image_file(path)
    except ValueError as err:
        return [Problem("error", str(path), str(err))]
    height, width = image.shape[:2]
    problems = []
    if width != 2 * height:
        problems.append(
            Problem(
                "warning",
                str(path),
                f"{width}x{height} is not 2:1: environment maps are read as equirectangular (latitude-longitude)",
            )
        )
    if not np.all(np.isfinite(image)):
        problems.append(Problem("warning", str(path), "has NaN or infinite pixels (render as black or fireflies)"))
    return problems


def pbr_problems(folder: Path) -> list[Problem]:
    """Incomplete sets (pbr.find_sets' lines) and the maps of complete sets that do not decode."""
    sets, lines = pbr.find_sets(folder)
    problems = [Problem("error", *line.rsplit(": ", 1)) for line in lines]  # "<set path>: <what is missing>"
    for pbr_set in sets:
        for kind, path in sorted(pbr_set.maps.items()):
            try:
                read_image_file(path)
            except ValueError as err:
                problems.append(Problem("error", str(path), f"{kind} map of PBR set {pbr_set.name!r} {err}"))
    return problems
