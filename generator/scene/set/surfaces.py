"""The material library: procedural PBR families (their randomized parameters are data,
assets/materials.yaml; their node graphs live in the Cycles adapter) and user PBR texture sets,
drawn for the table (recipe table.surface: library) and the room's floor, walls and shelf.

A drawn surface is a description Material with a `surface` record; its base colour is the family's
mean colour (what the Mitsuba scene, which has no node graphs, uses as its documented fallback).
"""

from __future__ import annotations

import colorsys
import functools
import hashlib
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from generator.recipe import Surfaces
from generator.rng import uniform
from generator.scene.description import Material, Surface
from generator.scene.set import pbr

LIBRARY = Path(__file__).resolve().parents[3] / "assets" / "materials.yaml"
PLACES = ("table", "floor", "wall", "shelf")


@dataclass(frozen=True)
class Family:
    name: str
    description: str
    covers: tuple[str, ...]
    color_a: dict
    color_b: dict
    scale: tuple[float, float]
    roughness: tuple[float, float]
    bump: tuple[float, float]
    detail: tuple[float, float]
    metallic: float = 0.0


@functools.cache
def families() -> dict[str, Family]:
    """The library's families by name, from assets/materials.yaml."""
    data = yaml.safe_load(LIBRARY.read_text())
    out = {}
    for name, f in data.items():
        ranges = {k: tuple(f[k]) for k in ("scale", "roughness", "bump", "detail")}
        metallic = float(f.get("metallic", 0.0))
        out[name] = Family(
            name, f["description"], tuple(f["covers"]), f["color_a"], f["color_b"], **ranges, metallic=metallic
        )
    return out


@functools.cache
def pbr_sets(folders: tuple[Path, ...]) -> tuple[pbr.PbrSet, ...]:
    """The complete PBR sets of the recipe's folders (sorted); each incomplete set warns once, naming it."""
    sets = []
    for folder in folders:
        found, problems = pbr.find_sets(folder)
        for candidate in found:
            broken = [str(path) for path in candidate.maps.values() if not _decodes(path)]
            if broken:
                problems.append(
                    f"{candidate.folder / candidate.name}: PBR set {candidate.name!r}: {broken[0]} does not decode"
                )
            else:
                sets.append(candidate)
        for problem in problems:
            warnings.warn(f"surfaces.pbr_folders: skipped {problem}", RuntimeWarning, stacklevel=2)
    return tuple(sets)


def _decodes(path: Path) -> bool:
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    return cv2.imread(str(path), cv2.IMREAD_REDUCED_GRAYSCALE_8 | cv2.IMREAD_ANYDEPTH) is not None


def sample_surface(rng: np.random.Generator, place: str, settings: Surfaces, store) -> Material:
    """A library material for `place` (table, floor, wall, shelf): a user PBR set with
    settings.pbr_probability when the folders hold any, else a family that may cover the place."""
    sets = pbr_sets(tuple(settings.pbr_folders))
    if sets and rng.uniform() < settings.pbr_probability:
        return _pbr_material(rng, sets[int(rng.integers(len(sets)))], settings, place, store)
    lib = families()
    names = [n for n in settings.families if place in lib[n].covers] or list(settings.families)
    family = lib[names[int(rng.integers(len(names)))]]
    a, b = _hsv(rng, family.color_a), _hsv(rng, family.color_b)
    surface = Surface(
        family=family.name,
        color_a=a,
        color_b=b,
        scale=uniform(rng, family.scale),
        bump=uniform(rng, family.bump),
        detail=uniform(rng, family.detail),
        offset=[float(x) for x in rng.uniform(0, 100, 3)],
    )
    return Material(
        name=f"{place}_{family.name}",
        transparent=False,
        material_class=family.name,
        base_color=[(x + y) / 2 for x, y in zip(a, b, strict=True)],
        metallic=family.metallic,
        roughness=uniform(rng, family.roughness),
        surface=surface,
    )


def _pbr_material(rng, found: pbr.PbrSet, settings: Surfaces, place: str, store) -> Material:
    maps = {kind: store.texture_file(path) for kind, path in sorted(found.maps.items())}
    surface = Surface(
        family="pbr",
        color_a=[1.0, 1.0, 1.0],
        color_b=[1.0, 1.0, 1.0],
        scale=1.0 / uniform(rng, settings.pbr_tile_m),
        bump=1.0,
        detail=0.0,
        offset=[float(x) for x in rng.uniform(0, 1, 3)],
        maps=maps,
        normal_convention=found.normal_convention,
        source=str(found.folder / found.name),
    )
    return Material(
        name=f"{place}_pbr_{found.name}",
        transparent=False,
        material_class="pbr",
        base_color=mean_color(found.maps["color"]),
        metallic=0.0,
        roughness=0.5,
        surface=surface,
    )


@functools.cache
def mean_color(path: Path) -> list[float]:
    """Linear-RGB mean of an sRGB colour map (read at 1/8 size): the Mitsuba fallback colour."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    image = cv2.imread(str(path), cv2.IMREAD_REDUCED_COLOR_8)
    if image is None:
        raise ValueError(f"{path}: the colour map does not decode (run `opacify assets check` on its folder)")
    srgb = image[..., ::-1].reshape(-1, 3).astype(np.float64) / 255.0
    return [round(float(x), 6) for x in srgb_to_linear(srgb).mean(0)]


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def copy_texture(path: Path, folder: Path) -> str:
    """A user texture copied once into `folder` as <sha256[:16]><suffix> (content-named, atomic)."""
    name = file_digest(Path(path)) + Path(path).suffix.lower()
    target = Path(folder) / name
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".tmp")
        shutil.copyfile(path, tmp)
        tmp.replace(target)
    return name


@functools.cache
def _digest(path: Path, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    stat = path.stat()
    return _digest(path.resolve(), stat.st_size, stat.st_mtime_ns)


def _hsv(rng, spec: dict) -> list[float]:
    """A linear-RGB colour from sRGB HSV ranges."""
    rgb = colorsys.hsv_to_rgb(uniform(rng, spec["hue"]), uniform(rng, spec["saturation"]), uniform(rng, spec["value"]))
    return [round(float(x), 6) for x in srgb_to_linear(rgb)]
