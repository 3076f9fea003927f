"""User PBR texture sets in the common file naming (ambientCG, Poly Haven): finding them in a folder
and saying what is wrong with the incomplete ones. Pure file-name logic, no image decoding (that is
`opacify assets check`'s job) and no bpy.

ambientCG names maps `<set>_<res>-<fmt>_Color.jpg`, `..._Roughness`, `..._NormalGL` / `..._NormalDX`,
`..._Displacement`; Poly Haven `<set>_diff_1k.jpg`, `_rough_`, `_nor_gl_` / `_nor_dx_`, `_disp_`.
A set is the maps sharing a folder and a name in front of the map token. A set is complete with a
colour, a roughness and a normal map; displacement, metalness and ambient occlusion are optional.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff")
REQUIRED = ("color", "roughness", "normal")
OPTIONAL = ("displacement", "metalness", "ao")
# file-name token -> (map, normal convention); longest tokens first so `normalgl` wins over `normal`
_TOKENS = {
    "basecolor": ("color", None),
    "base_color": ("color", None),
    "albedo": ("color", None),
    "diffuse": ("color", None),
    "color": ("color", None),
    "diff": ("color", None),
    "col": ("color", None),
    "roughness": ("roughness", None),
    "rough": ("roughness", None),
    "normalgl": ("normal", "gl"),
    "normal_gl": ("normal", "gl"),
    "nor_gl": ("normal", "gl"),
    "normaldx": ("normal", "dx"),
    "normal_dx": ("normal", "dx"),
    "nor_dx": ("normal", "dx"),
    "normal": ("normal", "gl"),
    "nrm": ("normal", "gl"),
    "displacement": ("displacement", None),
    "height": ("displacement", None),
    "disp": ("displacement", None),
    "metalness": ("metalness", None),
    "metallic": ("metalness", None),
    "metal": ("metalness", None),  # Poly Haven
    "ambientocclusion": ("ao", None),
    "ao": ("ao", None),
}
_NAME = re.compile(
    r"^(?P<set>.+?)[_-](?P<token>" + "|".join(sorted(map(re.escape, _TOKENS), key=len, reverse=True)) + r")"
    r"(?:[_-]\d+k)?$",
    re.IGNORECASE,
)


@dataclass(frozen=True)
class PbrSet:
    """One texture set: its name, folder and map files (`color`, `roughness`, `normal`, ...)."""

    name: str
    folder: Path
    maps: dict[str, Path] = field(default_factory=dict)
    normal_convention: str = "gl"  # "dx": the green channel points down (DirectX), flipped when rendered

    @property
    def missing(self) -> list[str]:
        return [m for m in REQUIRED if m not in self.maps]


def map_of(path: Path) -> tuple[str, str, str | None] | None:
    """(set name, map, normal convention) of an image file named in the common naming, else None."""
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        return None
    match = _NAME.match(path.stem)
    if match is None:
        return None
    kind, convention = _TOKENS[match["token"].lower()]
    return match["set"], kind, convention


def find_sets(folder: Path) -> tuple[list[PbrSet], list[str]]:
    """(complete sets, problems) of the image files under `folder` (recursively, sorted, so the
    order is the same on every machine). One problem line per incomplete set, naming its path and
    the missing maps; a set with both GL and DX normals uses GL."""
    folder = Path(folder)
    if not folder.is_dir():
        return [], [f"{folder}: not a folder"]
    found: dict[tuple[Path, str], dict[str, tuple[Path, str | None]]] = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        parsed = map_of(path)
        if parsed is None:
            continue
        name, kind, convention = parsed
        maps = found.setdefault((path.parent, name), {})
        if kind not in maps or convention == "gl":
            maps[kind] = (path, convention)
    sets, problems = [], []
    for (parent, name), maps in found.items():
        convention = maps["normal"][1] if "normal" in maps else "gl"
        pbr = PbrSet(name, parent, {k: p for k, (p, _) in maps.items()}, convention or "gl")
        if pbr.missing:
            expected = ", ".join(f"*_{m.capitalize()}" for m in pbr.missing)
            problems.append(
                f"{parent / name}: PBR set {name!r} has no {' or '.join(pbr.missing)} map (expected {expected})"
            )
        else:
            sets.append(pbr)
    if not found:
        problems.append(f"{folder}: no PBR maps (files named like *_Color, *_Roughness, *_NormalGL)")
    return sets, problems
