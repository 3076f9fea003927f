"""Tone curves: exposed, scene-referred linear Rec.709 RGB -> display-referred sRGB in [0, 1], then 8 bits.

The recipe's `camera.tone` picks one of `generator.recipe.TONE_CURVES`:

- `standard`: the IEC 61966-2-1 sRGB curve on values clipped to [0, 1] (`generator.image_codecs.srgb_encode`,
  the curve `image_codecs.srgb8` quantises), i.e. Blender's "Standard" view. It needs no Blender files.
- `agx`, `filmic`: Blender's "AgX" and "Filmic" views on the "sRGB" display, look "None", exposure 0,
  gamma 1, reproduced in numpy from the OpenColorIO config Blender ships (`config.ocio` with its LUT
  files, in bpy's `<version>/datafiles/colormanagement/`; the `OCIO` environment variable overrides it,
  as it does for Blender). This module interprets the part of OCIO v2 those views use: colour-space,
  group, matrix, allocation (uniform and lg2), exponent and exponent-with-linear transforms and file
  transforms of .spimtx matrices, .cube 3D LUTs (tetrahedral or trilinear) and .spi1d 1D LUTs
  (linear), each in the direction the config names. Colour-space conversions go through the config's
  reference spaces as OCIO does, and scene- and display-referred spaces are bridged by its default
  view transform. Adjacent matrices are folded into one and an encode/decode pair of the same curve is
  dropped, as OCIO's optimiser does; otherwise each step is evaluated as OCIO's CPU processor does it.

With Blender 5.0's config (4.5 writes the same graph as v1-style display colour spaces, with the
same LUT files and matrices that differ in the 4th decimal) the views come out as:

- AgX ("AgX Base Rec.1886" view transform, sRGB display): Linear Rec.709 -> Linear CIE-XYZ E ->
  Linear FilmLight E-Gamut (one folded 3x3 matrix); lg2 allocation [-12.47393, 12.5260688117]
  (log2, then fit to [0, 1]); AgX_Base_sRGB.cube (57^3, tetrahedral); x^2.4 (the LUT encodes for a
  2.4-gamma Rec.1886 display); -> XYZ D65 -> Linear Rec.709 (folded, ~identity); the sRGB piecewise
  encoding (OCIO's exponent-with-linear, gamma 2.4 offset 0.055, inverse).
- Filmic ("Filmic sRGB" view transform): Linear Rec.709 -> XYZ E -> Linear Rec.709 (~identity); lg2
  allocation [-12.473931188, 12.526068812]; filmic_desat_33.cube (33^3, tetrahedral); uniform
  allocation [0, 0.66]; filmic_to_0-70_1-03.spi1d (4096 entries, linear) - the base contrast, which
  is the view with look "None" (the "Medium Contrast" look is an empty group); the trailing sRGB
  decode / encode around an identity matrix cancels.

`describe(curve)` lists the compiled steps. Blender's own renders of the same linear values agree
within one 8-bit code (tests/test_tone.py, render tier); results are clipped to [0, 1] here.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from generator.image_codecs import quantize8, srgb_encode
from generator.recipe import TONE_CURVES

BLENDER_VIEWS = {"agx": "AgX", "filmic": "Filmic"}  # TONE_CURVES -> Blender's view names
DISPLAY = "sRGB"
_FLT_MIN = float(np.finfo(np.float32).tiny)  # OCIO's log floor for values <= 0
_HUGE = 1e30  # inputs are clipped to +-this before any matrix
_CHUNK = 1 << 14  # pixels per pass through the steps
_MAX_DEPTH = 32  # colour-space references deeper than this are a cycle in the config


def tone_map(linear: np.ndarray, curve: str) -> np.ndarray:
    """Exposed linear Rec.709 RGB (..., 3) -> display-referred float32 in [0, 1] for an sRGB display."""
    if curve not in TONE_CURVES:
        raise ValueError(f"camera.tone: {curve!r} is not a tone curve; allowed: {list(TONE_CURVES)}")
    linear = np.asarray(linear)
    if linear.ndim == 0 or linear.shape[-1] != 3:
        raise ValueError(f"tone_map: linear image must end in 3 channels (RGB), got shape {linear.shape}")
    if curve == "standard":
        return srgb_encode(linear)
    # finite and far from float32's overflow, so matrices never make inf - inf (2**12.5 is already white)
    rgb = np.clip(np.nan_to_num(linear.astype(np.float32), nan=0.0), -_HUGE, _HUGE).reshape(-1, 3).T.copy()
    steps = _blender_pipeline(curve)
    for start in range(0, rgb.shape[1], _CHUNK):  # chunks keep the temporaries in cache (2x faster at VGA)
        part = rgb[:, start : start + _CHUNK]
        for step in steps:
            part = step(part)
        rgb[:, start : start + _CHUNK] = part
    return np.clip(rgb, 0.0, 1.0).T.reshape(linear.shape).astype(np.float32, order="C")


@functools.cache
def linear_white(curve: str) -> float:
    """The smallest linear grey that `curve` turns into code 255 (1.0 for standard; AgX and Filmic
    compress highlights, so their white lies several stops higher). Bisection in log2."""
    lo, hi = -8.0, 16.0
    for _ in range(40):
        mid = (lo + hi) / 2
        white = to_uint8(tone_map(np.full((1, 3), 2.0**mid, np.float32), curve))[0, 1] == 255
        lo, hi = (lo, mid) if white else (mid, hi)
    return float(2.0**hi)


def to_uint8(display: np.ndarray) -> np.ndarray:
    """Display-referred [0, 1] -> uint8: round(x * 255), clipped (the rounding of image_codecs.srgb8)."""
    return quantize8(display)


def describe(curve: str) -> list[str]:
    """The steps `tone_map` applies for `curve`, one line each (with the config file for Blender's views)."""
    if curve == "standard":
        return ["clip to [0, 1] (NaN -> 0)", "IEC 61966-2-1 sRGB encoding"]
    if curve not in BLENDER_VIEWS:
        raise ValueError(f"camera.tone: {curve!r} is not a tone curve; allowed: {list(TONE_CURVES)}")
    config = blender_config_path(curve)
    steps = _compile_view(str(config), DISPLAY, BLENDER_VIEWS[curve])
    return [f"Blender view {BLENDER_VIEWS[curve]!r}, display {DISPLAY!r}, look None, from {config}"] + [
        s.text for s in steps
    ]


def blender_config_path(curve: str = "agx") -> Path:
    """Blender's OCIO config: $OCIO if set (Blender honours it too), else the one bpy ships."""
    if os.environ.get("OCIO"):
        path = Path(os.environ["OCIO"])
        if not path.is_file():
            raise FileNotFoundError(f"camera.tone {curve!r}: OCIO={path} is not a file (Blender's OCIO config)")
        return path
    found = sorted(_bpy_datafiles().glob("*/datafiles/colormanagement/config.ocio"))
    blender_dir = Path(sys.executable).resolve().parents[2:3]  # a Blender binary's <version>/python/bin/
    found = found or [p for d in blender_dir for p in sorted(d.glob("datafiles/colormanagement/config.ocio"))]
    if not found:
        raise FileNotFoundError(
            f"camera.tone {curve!r} needs Blender's colour management files "
            "(bpy/<version>/datafiles/colormanagement/config.ocio and its LUTs), found none: "
            "install bpy (pip install bpy==5.0.1), set OCIO=<path to config.ocio>, or use tone: standard"
        )
    return found[-1]


def _bpy_datafiles() -> Path:
    """bpy's package folder, found without importing bpy (a missing folder when bpy is absent)."""
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):  # a bpy module without a spec, e.g. inside some embedders
        spec = None
    locations = list(spec.submodule_search_locations or []) if spec else []
    return Path(locations[0]) if locations else Path("/nonexistent-bpy")


def _blender_pipeline(curve: str) -> tuple[_Step, ...]:
    return _compile_view(str(blender_config_path(curve)), DISPLAY, BLENDER_VIEWS[curve])


# ------------------------------------------------------------------------------------------- steps
@dataclass(frozen=True)
class _Step:
    """One vectorised operation on planar (3, N) float32 RGB (OCIO's CPU processor computes in float32),
    with the line `describe` shows."""

    text: str
    apply: Callable[[np.ndarray], np.ndarray]
    matrix: tuple | None = None  # (3x3, offset) for affine steps, so neighbours can be folded
    curve: tuple | None = None  # (kind, parameters, inverse) for steps an inverse twin cancels

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return self.apply(rgb)


def _affine(m: np.ndarray, b: np.ndarray, text: str) -> _Step:
    m, b = np.asarray(m, np.float64), np.asarray(b, np.float64)
    m32, b32 = m.astype(np.float32), b.astype(np.float32)[:, None]
    return _Step(text, lambda rgb: m32 @ rgb + b32, matrix=(m, b))


def _log2_step(offset: float, inverse: bool) -> _Step:
    if inverse:
        return _Step(f"2**x - {offset:g}", lambda rgb: np.exp2(rgb) - offset, curve=("lg2", offset, True))
    text = f"log2(max(x + {offset:g}, FLT_MIN))"
    return _Step(text, lambda rgb: np.log2(np.maximum(rgb + offset, _FLT_MIN)), curve=("lg2", offset, False))


def _power_step(exponent: np.ndarray) -> _Step:
    exponent32 = exponent.astype(np.float32)[:, None]
    return _Step(f"max(x, 0) ** {exponent.tolist()}", lambda rgb: np.power(np.maximum(rgb, 0.0), exponent32))


def _moncurve_step(gamma: float, offset: float, inverse: bool) -> _Step:
    """OCIO's ExponentWithLinearTransform: forward decodes ((x + o) / (1 + o)) ** g above the break and a
    line below (negatives extend the line); inverse encodes."""
    brk = offset / (gamma - 1.0)
    slope = ((brk + offset) / (1.0 + offset)) ** gamma / brk
    knee = brk * slope

    def encode(y):
        return np.where(y <= knee, y / slope, (1.0 + offset) * np.power(np.maximum(y, knee), 1 / gamma) - offset)

    def decode(x):
        return np.where(x <= brk, x * slope, np.power((np.maximum(x, brk) + offset) / (1.0 + offset), gamma))

    text = f"{'encode' if inverse else 'decode'} gamma {gamma:g} offset {offset:g} with a linear toe"
    return _Step(text, encode if inverse else decode, curve=("moncurve", (gamma, offset), inverse))


def _fold(steps: list[_Step]) -> tuple[_Step, ...]:
    """Fold adjacent affine steps, drop identities and cancel a curve followed by its own inverse."""
    out: list[_Step] = []
    for step in steps:
        prev = out[-1] if out else None
        if prev is not None and prev.matrix is not None and step.matrix is not None:
            (m1, b1), (m2, b2) = prev.matrix, step.matrix
            out[-1] = _affine(m2 @ m1, m2 @ b1 + b2, f"{prev.text}; {step.text}")
        elif prev is not None and prev.curve and step.curve and _inverse_twins(prev.curve, step.curve):
            out.pop()
            continue
        else:
            out.append(step)
        last = out[-1]
        if last.matrix is not None and np.allclose(last.matrix[0], np.eye(3), atol=1e-6) and not last.matrix[1].any():
            out.pop()
    return tuple(out) if len(out) == len(steps) else _fold(out)


def _inverse_twins(a: tuple, b: tuple) -> bool:
    return a[:2] == b[:2] and a[2] != b[2]


# -------------------------------------------------------------------------------------------- LUTs
@functools.lru_cache(maxsize=16)
def _read_cube(path: str) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """An Iridas/Resolve .cube 3D LUT as planes[channel, (r * n + g) * n + b] (red varies fastest in the
    file), its size n and its input domain (3, 1) each."""
    size, lo, hi, rows = None, np.zeros(3), np.ones(3), []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        words = line.split()
        if not words or words[0].startswith("#") or words[0] == "TITLE":
            continue
        key = words[0]
        if key == "LUT_3D_SIZE":
            size = int(words[1])
        elif key == "DOMAIN_MIN":
            lo = np.array(words[1:4], np.float64)
        elif key == "DOMAIN_MAX":
            hi = np.array(words[1:4], np.float64)
        elif key[0].isalpha():
            raise ValueError(f"{path}: only 3D .cube LUTs are supported, found {key}")
        else:
            rows.append(line)
    table = np.array(" ".join(rows).split(), np.float64)
    if size is None or size < 2 or table.size != size**3 * 3:
        raise ValueError(f"{path}: LUT_3D_SIZE {size} does not match its {table.size // 3} entries")
    planes = table.reshape(size, size, size, 3).transpose(3, 2, 1, 0).reshape(3, -1)
    return (
        np.ascontiguousarray(planes, np.float32),
        size,
        lo.astype(np.float32)[:, None],
        hi.astype(np.float32)[:, None],
    )


@functools.lru_cache(maxsize=16)
def _read_spi1d(path: str) -> tuple[np.ndarray, float, float]:
    """A Sony Pictures Imageworks .spi1d 1D LUT: table (n, 1 or 3), input domain [lo, hi]."""
    text = Path(path).read_text(encoding="utf-8")
    header, _, body = text.partition("{")
    fields = dict(line.split(None, 1) for line in header.splitlines() if line.strip())
    lo, hi = (float(v) for v in fields.get("From", "0 1").split())
    components = int(fields.get("Components", "1"))
    table = np.array(body.partition("}")[0].split(), np.float64)
    if table.size != int(fields["Length"]) * components:
        raise ValueError(f"{path}: Length {fields['Length']} x {components} does not match {table.size} values")
    return table.reshape(-1, components), lo, hi


@functools.lru_cache(maxsize=16)
def _read_spimtx(path: str) -> tuple[np.ndarray, np.ndarray]:
    """An .spimtx matrix: 3 rows of (3 coefficients, offset in 16-bit code values, as OCIO reads it)."""
    values = np.array(Path(path).read_text(encoding="utf-8").split(), np.float64).reshape(3, 4)
    return values[:, :3], values[:, 3] / 65535.0


def _tetrahedral(planes: np.ndarray, n: int, t: np.ndarray) -> np.ndarray:
    """Tetrahedral interpolation of a LUT stored as planes[channel, (r * n + g) * n + b] at t (3, N),
    already in index units [0, n - 1]: from the cell's corner along the axis of the largest fraction, on
    to the corner opposite the axis of the smallest, then to the far corner."""
    corner = np.minimum(t.astype(np.int32), n - 2)  # t >= 0: truncation is floor
    fr, fg, fb = t - corner.astype(np.float32)
    stride = np.array([n * n, n, 1], np.int32)
    i0 = corner[0] * stride[0] + corner[1] * stride[1] + corner[2]
    r_hi = (fr >= fg) & (fr >= fb)
    g_hi = ~r_hi & (fg >= fb)
    r_lo = (fr < fg) & (fr < fb)
    g_lo = ~r_lo & (fg < fb)
    i1 = i0 + 1 + r_hi * (stride[0] - 1) + g_hi * (stride[1] - 1)
    i3 = i0 + stride.sum()
    i2 = i3 - 1 - r_lo * (stride[0] - 1) - g_lo * (stride[1] - 1)
    hi, lo = np.maximum(np.maximum(fr, fg), fb), np.minimum(np.minimum(fr, fg), fb)
    mid = fr + fg + fb - hi - lo
    out = np.empty_like(t)
    for c, plane in enumerate(planes):
        c0, c1, c2, c3 = plane.take(i0), plane.take(i1), plane.take(i2), plane.take(i3)
        out[c] = c0 + (c1 - c0) * hi + (c2 - c1) * mid + (c3 - c2) * lo
    return out


def _trilinear(planes: np.ndarray, n: int, t: np.ndarray) -> np.ndarray:
    """Trilinear interpolation, same layout as _tetrahedral."""
    corner = np.minimum(t.astype(np.int32), n - 2)
    frac = t - corner.astype(np.float32)
    out = np.zeros_like(t)
    for d in np.ndindex(2, 2, 2):
        step = np.array(d)[:, None]
        weight = np.prod(np.where(step == 1, frac, 1 - frac), axis=0)
        index = ((corner[0] + d[0]) * n + corner[1] + d[1]) * n + corner[2] + d[2]
        out += weight * planes[:, index]
    return out


def _lut3d_step(path: Path, interpolation: str) -> _Step:
    planes, n, lo, hi = _read_cube(str(path))
    interp = _trilinear if interpolation == "linear" else _tetrahedral

    def apply(rgb):
        return interp(planes, n, np.clip((rgb - lo) / (hi - lo), 0.0, 1.0) * (n - 1))

    return _Step(f"{path.name} ({n}^3 3D LUT, {interp.__name__.strip('_')})", apply)


def _lut1d_step(path: Path) -> _Step:
    table, lo, hi = _read_spi1d(str(path))
    n = table.shape[0]
    planes = np.ascontiguousarray(np.broadcast_to(table, (n, 3)).T, np.float32)

    def apply(rgb):
        t = np.clip((rgb - lo) / (hi - lo), 0.0, 1.0) * (n - 1)
        i = np.minimum(t.astype(np.int32), n - 2)
        f = t - i.astype(np.float32)
        return np.stack([plane.take(i[c]) * (1 - f[c]) + plane.take(i[c] + 1) * f[c] for c, plane in enumerate(planes)])

    return _Step(f"{path.name} ({n}-entry 1D LUT, linear)", apply)


# ------------------------------------------------------------------------------------- OCIO graph
class _Loader(yaml.SafeLoader):
    """YAML with OCIO's `!<Type>` tags: a tagged mapping gets its type under "_type"."""


def _tagged(loader, tag, node):
    if isinstance(node, yaml.MappingNode):
        return {**loader.construct_mapping(node, deep=True), "_type": tag}
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_Loader.add_multi_constructor("", _tagged)


class _Config:
    """The colour spaces, roles and view transforms of one config.ocio, resolved to _Steps."""

    def __init__(self, path: Path):
        self.path = path
        self.data = yaml.load(path.read_text(encoding="utf-8"), Loader=_Loader)
        self.spaces: dict[str, tuple[dict, str]] = {}
        for key, referred in (("colorspaces", "scene"), ("display_colorspaces", "display")):
            for space in self.data.get(key) or []:
                for name in [space["name"], *(space.get("aliases") or [])]:
                    self.spaces[str(name).lower()] = (space, referred)
        self.roles = {str(k).lower(): v for k, v in (self.data.get("roles") or {}).items()}
        self.view_transforms = {vt["name"]: vt for vt in self.data.get("view_transforms") or []}

    def space(self, name: str) -> tuple[dict, str]:
        key = str(name).lower()
        if key not in self.spaces and key in self.roles:
            key = str(self.roles[key]).lower()
        if key not in self.spaces:
            raise ValueError(f"{self.path}: colour space or role {name!r} is not defined")
        return self.spaces[key]

    def view(self, display: str, view: str) -> list[_Step]:
        views = {v["name"]: v for v in (self.data.get("displays") or {}).get(display) or []}
        if view not in views:
            raise ValueError(f"{self.path}: display {display!r} has no view {view!r}; it has {sorted(views)}")
        entry = views[view]
        if "view_transform" not in entry:  # a v1-style view: a colour space seen from scene_linear
            return self.convert("scene_linear", entry["colorspace"])
        transform = self.view_transforms[entry["view_transform"]]
        target = entry.get("display_colorspace", display)
        target = display if target == "<USE_DISPLAY_NAME>" else target
        src, src_referred = self.space("scene_linear")
        steps = self.to_reference(src, 0) + self.bridge(src_referred, "scene")
        steps += self.reference_side(transform, "from_scene_reference", "to_scene_reference", 0)
        dst, dst_referred = self.space(target)
        return steps + self.bridge("display", dst_referred) + self.from_reference(dst, 0)

    def convert(self, src_name: str, dst_name: str, depth: int = 0) -> list[_Step]:
        (src, src_referred), (dst, dst_referred) = self.space(src_name), self.space(dst_name)
        if src is dst or src.get("isdata") or dst.get("isdata"):
            return []
        return self.to_reference(src, depth) + self.bridge(src_referred, dst_referred) + self.from_reference(dst, depth)

    def bridge(self, src_referred: str, dst_referred: str) -> list[_Step]:
        """Scene <-> display reference spaces meet through the default view transform, as in OCIO v2."""
        if src_referred == dst_referred:
            return []
        name = self.data.get("default_view_transform") or next(iter(self.view_transforms))
        steps = self.reference_side(self.view_transforms[name], "from_scene_reference", "to_scene_reference", 0)
        return steps if dst_referred == "display" else _inverse(steps, f"inverse of view transform {name!r}")

    def from_reference(self, space: dict, depth: int) -> list[_Step]:
        keys = ("from_scene_reference", "from_display_reference", "from_reference")
        return self.reference_side(space, keys, ("to_scene_reference", "to_display_reference", "to_reference"), depth)

    def to_reference(self, space: dict, depth: int) -> list[_Step]:
        keys = ("to_scene_reference", "to_display_reference", "to_reference")
        return self.reference_side(
            space, keys, ("from_scene_reference", "from_display_reference", "from_reference"), depth
        )

    def reference_side(self, space: dict, forward_keys, inverse_keys, depth: int) -> list[_Step]:
        """The transform under one of forward_keys, else the inverse of one under inverse_keys, else []."""
        forward_keys = (forward_keys,) if isinstance(forward_keys, str) else forward_keys
        inverse_keys = (inverse_keys,) if isinstance(inverse_keys, str) else inverse_keys
        for key in forward_keys:
            if space.get(key) is not None:
                return self.transform(space[key], False, depth + 1)
        for key in inverse_keys:
            if space.get(key) is not None:
                return self.transform(space[key], True, depth + 1)
        return []

    def transform(self, node: dict, inverse: bool, depth: int) -> list[_Step]:
        if depth > _MAX_DEPTH:
            raise ValueError(f"{self.path}: colour space references nest deeper than {_MAX_DEPTH} (a cycle?)")
        inverse ^= node.get("direction", "forward") == "inverse"
        kind = node.get("_type")
        if kind == "GroupTransform":
            children = node.get("children") or []
            if inverse:
                return [s for child in reversed(children) for s in self.transform(child, True, depth)]
            return [s for child in children for s in self.transform(child, False, depth)]
        if kind == "ColorSpaceTransform":
            src, dst = (node["dst"], node["src"]) if inverse else (node["src"], node["dst"])
            return self.convert(src, dst, depth + 1)
        if kind == "MatrixTransform":
            values = np.array(node["matrix"], np.float64).reshape(4, 4)
            offset = np.array(node.get("offset", [0, 0, 0, 0]), np.float64)[:3]
            return [_matrix(values[:3, :3], offset, inverse, "matrix")]
        if kind == "FileTransform":
            return [self.file_step(node["src"], node.get("interpolation", "best"), inverse)]
        if kind == "AllocationTransform":
            return _allocation(node.get("allocation", "uniform"), node.get("vars"), inverse)
        if kind == "ExponentTransform":
            value = np.broadcast_to(np.array(node["value"], np.float64).ravel(), (4,))[:3]
            return [_power_step(1.0 / value if inverse else value)]
        if kind == "ExponentWithLinearTransform":
            gamma, offset = (float(np.ravel(node[k])[0]) for k in ("gamma", "offset"))
            return [_moncurve_step(gamma, offset, inverse)]
        raise ValueError(f"{self.path}: OCIO {kind} is not implemented by generator.imaging.tone")

    def file_step(self, name: str, interpolation: str, inverse: bool) -> _Step:
        path = self.find_file(name)
        if path.suffix == ".spimtx":
            m, b = _read_spimtx(str(path))
            return _matrix(m, b, inverse, path.name)
        if inverse:
            raise ValueError(f"{self.path}: the inverse of LUT {name} is not implemented by generator.imaging.tone")
        if path.suffix == ".cube":
            return _lut3d_step(path, interpolation)
        if path.suffix == ".spi1d":
            return _lut1d_step(path)
        raise ValueError(f"{self.path}: LUT format {path.suffix} ({name}) is not implemented by generator.imaging.tone")

    def find_file(self, name: str) -> Path:
        folders = [self.path.parent / p for p in str(self.data.get("search_path") or ".").split(":")]
        for folder in [*folders, self.path.parent]:
            if (folder / name).is_file():
                return folder / name
        raise FileNotFoundError(f"{self.path}: LUT file {name} not found in its search_path {folders}")


def _matrix(m: np.ndarray, b: np.ndarray, inverse: bool, text: str) -> _Step:
    if inverse:
        inv = np.linalg.inv(m)
        return _affine(inv, -inv @ b, f"inverse {text}")
    return _affine(m, b, text)


def _allocation(kind: str, variables, inverse: bool) -> list[_Step]:
    """OCIO AllocationTransform: uniform = fit [lo, hi] -> [0, 1]; lg2 = log2(x + offset), then that fit."""
    lo, hi, *rest = [float(v) for v in variables] if variables else ([0.0, 1.0] if kind == "uniform" else [-10.0, 6.0])
    scale = 1.0 / (hi - lo)
    fit = _affine(np.eye(3) * scale, np.full(3, -lo * scale), f"fit [{lo:g}, {hi:g}] -> [0, 1]")
    if kind == "uniform":
        return _inverse([fit], "inverse fit") if inverse else [fit]
    if kind != "lg2":
        raise ValueError(f"OCIO allocation {kind!r} is not implemented by generator.imaging.tone")
    log = _log2_step(rest[0] if rest else 0.0, inverse)
    return [*_inverse([fit], "inverse fit"), log] if inverse else [log, fit]


def _inverse(steps: list[_Step], text: str) -> list[_Step]:
    """The inverse of affine steps only (a bridge or a fit); anything else is a config this cannot run."""
    out = []
    for step in reversed(steps):
        if step.matrix is None:
            raise ValueError(f"{text}: step {step.text!r} has no inverse in generator.imaging.tone")
        out.append(_matrix(*step.matrix, True, step.text))
    return out


@functools.lru_cache(maxsize=8)
def _compile_view(config_path: str, display: str, view: str) -> tuple[_Step, ...]:
    return tuple(_named(step) for step in _fold(_Config(Path(config_path)).view(display, view)))


def _named(step: _Step) -> _Step:
    """A folded affine step described by its matrix (and what it was folded from)."""
    if step.matrix is None or "; " not in step.text:
        return step
    m, b = step.matrix
    offset = f" + {np.round(b, 7).tolist()}" if b.any() else ""
    text = f"3x3 matrix {np.round(m, 7).tolist()}{offset} (from: {step.text})"
    return _Step(text, step.apply, step.matrix, step.curve)
