"""Mitsuba 3 adapter: SceneDescription -> Stokes images (S0..S3) plus depth/normal AOVs (STOKES).

The only module that imports mitsuba, on first use (`import_mitsuba`), not at import. It renders
the very scene the Cycles adapter renders: the stored PLY meshes (split per material part), poses,
camera K and pose, HDR, rotation, strength.

Variants: the LLVM-vectorized polarized variant when a recent libLLVM is present (drjit crashes
on LLVM 15 with "Cannot select: fmaximum"), else the scalar polarized one. The pip wheel has no
scalar mono polarized variant, so mono on scalar renders spectral and reduces it to luminance.
"""

from __future__ import annotations

import functools
import glob
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from generator import storage
from generator.labels.polarization import PolarizationUnavailable
from generator.render.base import STOKES
from generator.render.mitsuba.scene_dict import scene_dict
from generator.scene.description import SceneDescription
from generator.scene.objects.meshes import part_ply
from generator.scene.set import environments

MIN_LLVM = 16


def find_libllvm() -> str | None:
    """A libLLVM new enough for drjit: $DRJIT_LIBLLVM_PATH if set, else the newest system one >= 16."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    found = []
    for path in glob.glob("/usr/lib/*/libLLVM-*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        digits = "".join(ch if ch.isdigit() else " " for ch in Path(path).name).split()
        if digits and int(digits[0]) >= MIN_LLVM:
            found.append((int(digits[0]), path))
    return max(found)[1] if found else None


@functools.lru_cache(maxsize=1)
def import_mitsuba():
    """(mitsuba, drjit), imported on the first call: DRJIT_LIBLLVM_PATH must be set before drjit loads."""
    llvm = find_libllvm()
    if llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    import drjit  # noqa: PLC0415 - DRJIT_LIBLLVM_PATH must be set before drjit loads
    import mitsuba  # noqa: PLC0415 - mitsuba loads drjit: after DRJIT_LIBLLVM_PATH is set

    return mitsuba, drjit


def variant_candidates(spectral: bool, device: str) -> list[str]:
    colour = "spectral" if spectral else "mono"
    out = []
    if device == "gpu":
        out.append(f"cuda_ad_{colour}_polarized")
    if find_libllvm():
        out.append(f"llvm_ad_{colour}_polarized")
    out.append("scalar_spectral_polarized")
    return out


def choose_variant(spectral: bool, device: str = "cpu", preference: str = "auto") -> str:
    """The first polarized variant that loads here; PolarizationUnavailable names the fix."""
    mi, _ = import_mitsuba()
    candidates = variant_candidates(spectral, device)
    if preference != "auto":
        candidates = [v for v in candidates if v.startswith(preference)] or [preference]
    errors = []
    for variant in candidates:
        if variant not in mi.variants():
            errors.append(f"{variant}: not compiled into this mitsuba build")
            continue
        try:
            mi.set_variant(variant)
            return variant
        except Exception as err:  # noqa: BLE001 - try the next variant, report all
            errors.append(f"{variant}: {err}")
    raise PolarizationUnavailable(
        "no polarized Mitsuba variant can load here (" + "; ".join(errors) + "). Fix: `pip install mitsuba` "
        "(polarized variants ship in the wheel); for the fast LLVM variant install libLLVM >= 16 "
        "(Debian: `apt-get install libllvm19`) or set DRJIT_LIBLLVM_PATH."
    )


@dataclass
class StokesRender:
    stokes: np.ndarray  # (H, W, 4) S0..S3 (mono) or (H, W, 4, 3) RGB
    depth: np.ndarray  # (H, W) z-depth of the first hit along the optical axis, 0 where none
    normal_world: np.ndarray  # (H, W, 3)
    variant: str
    fallbacks: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _z_depth(t: np.ndarray, desc: SceneDescription) -> np.ndarray:
    """Mitsuba's depth AOV is the ray parameter from the near-clip plane; convert to z-depth."""
    c = desc.camera
    u, v = np.meshgrid(np.arange(c.width, dtype=float), np.arange(c.height, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(np.asarray(c.K)).T
    cos = 1.0 / np.linalg.norm(rays, axis=-1)
    t = np.nan_to_num(t)
    return np.where(t > 0, t * cos + c.clip_start, 0.0).astype(np.float32)


class MitsubaRenderer:
    """Renders the Stokes images of SceneDescriptions with the first polarized variant that loads."""

    capabilities = frozenset({STOKES})

    @staticmethod
    def preflight(recipe) -> str:
        """The variant a run of `recipe` will render with; PolarizationUnavailable when none loads."""
        p = recipe.polarization
        return choose_variant(p.spectral, recipe.render.device, p.variant)

    def __init__(
        self,
        dataset_dir: str | Path,
        spectral: bool = False,
        spp: int = 64,
        max_depth: int = 12,
        device: str = "cpu",
        preference: str = "auto",
    ):
        self.dataset_dir = Path(dataset_dir)
        self.spectral, self.spp, self.max_depth = spectral, spp, max_depth
        self.variant = choose_variant(spectral, device, preference)
        self.device_used = self.variant.split("_")[0]  # cuda, llvm or scalar
        self.mono = not spectral
        self._parts = Path(tempfile.mkdtemp(prefix="opacify-mitsuba-"))

    def _part_mesh(self, mesh: str, part: int) -> str | None:
        path = part_ply(storage.asset_path(self.dataset_dir, mesh), part, self._parts)
        return None if path is None else str(path)

    def render(self, desc: SceneDescription, needs: frozenset[str] = frozenset({STOKES})) -> StokesRender:
        if not set(needs) <= self.capabilities:
            raise ValueError(f"Mitsuba cannot render {sorted(set(needs) - self.capabilities)}")
        mi, dr = import_mitsuba()
        mi.set_variant(self.variant)
        t0 = time.perf_counter()
        env = environments.resolve_environment(desc.environment, self.dataset_dir)
        scene_data, notes = scene_dict(
            desc,
            self._part_mesh,
            str(env),
            spp=self.spp,
            max_depth=self.max_depth,
            transform=lambda m: mi.ScalarTransform4f(np.asarray(m, dtype=np.float64)),
        )
        scene = mi.load_dict(scene_data)
        mi.render(scene)
        bitmap = scene.sensors()[0].film().bitmap()
        names = [bitmap.struct_()[i].name for i in range(bitmap.channel_count())]
        data = np.array(bitmap, copy=True)
        channels = {n: data[..., i] for i, n in enumerate(names)}
        del scene
        dr.flush_malloc_cache()
        return StokesRender(
            stokes=self._stokes(channels),
            depth=_z_depth(channels["dd.T"], desc),
            normal_world=np.stack([channels[f"nn.{c}"] for c in "XYZ"], -1).astype(np.float32),
            variant=self.variant,
            fallbacks=notes,
            seconds=time.perf_counter() - t0,
        )

    def _stokes(self, ch: dict) -> np.ndarray:
        rgb = np.stack([np.stack([ch[f"S{i}.{c}"] for c in "RGB"], -1) for i in range(4)], axis=2)
        if self.mono:  # mono variants replicate one value; scalar spectral reduces to luminance
            weights = np.array([0.2126, 0.7152, 0.0722], np.float32)
            return (rgb @ weights).astype(np.float32)
        return rgb.astype(np.float32)

    def close(self) -> None:
        shutil.rmtree(self._parts, ignore_errors=True)
