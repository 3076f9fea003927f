"""Tone curves (generator.imaging.tone): standard is image_codecs.srgb8's curve byte for byte; AgX and Filmic
are Blender's views reproduced from its config.ocio, checked on known points, on a miniature config
with closed-form answers, and (render tier) against Blender's own colour management."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from generator import image_codecs as codecs
from generator.imaging import tone
from generator.recipe import TONE_CURVES

# Blender's 8-bit sRGB code for scene-linear 0.18 (middle grey) through each view, look None: measured
# with image.save_render in Blender 5.0.1 and 4.5 (the same in both); the render tier re-measures it.
MIDDLE_GREY_CODE = {"standard": 118, "agx": 118, "filmic": 128}
BLENDER_VIEW = {"standard": "Standard", "agx": "AgX", "filmic": "Filmic"}


def _blender_config_or_skip() -> Path:
    try:
        return tone.blender_config_path()
    except FileNotFoundError as e:
        pytest.skip(str(e))


@pytest.fixture
def blender_views():
    _blender_config_or_skip()


# ------------------------------------------------------------------------------------------ standard
def test_curves_are_the_recipes():
    assert set(tone.BLENDER_VIEWS) | {"standard"} == set(TONE_CURVES)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_standard_is_codecs_srgb8_byte_for_byte(dtype):
    rng = np.random.default_rng(12)
    linear = rng.uniform(-0.5, 1.5, (240, 320, 3)).astype(dtype)
    linear[rng.random(linear.shape) < 0.01] = np.nan
    linear[0, :4] = [[np.inf, -np.inf, 7.5], [0.0031308, 1.0, 0.0], [-1e-9, 1.0000001, 0.5], [0.18, 0.214, 1e30]]
    np.testing.assert_array_equal(tone.to_uint8(tone.tone_map(linear, "standard")), codecs.srgb8(linear))


def test_standard_needs_no_blender_files(monkeypatch):
    monkeypatch.setattr(tone, "blender_config_path", lambda curve="agx": pytest.fail("looked for Blender"))
    assert tone.to_uint8(tone.tone_map(np.full((1, 1, 3), 0.18), "standard")).tolist() == [[[118] * 3]]


def test_blenders_standard_view_through_the_config_is_the_iec_curve(blender_views):
    """The graph interpreter on Blender's own Standard view (matrices that cancel, OCIO's
    exponent-with-linear sRGB encoding) lands within one code of the IEC closed form."""
    steps = tone._compile_view(str(tone.blender_config_path()), "sRGB", "Standard")
    x = np.linspace(0, 1, 4097, dtype=np.float32)[None].repeat(3, axis=0)
    for step in steps:
        x = step(x)
    ours = tone.to_uint8(x.T).astype(int)
    assert np.abs(ours - codecs.srgb8(np.linspace(0, 1, 4097)[:, None].repeat(3, 1))).max() <= 1


# --------------------------------------------------------------------------------------- AgX, Filmic
@pytest.mark.parametrize("curve", TONE_CURVES)
def test_middle_grey_black_and_highlights(curve, blender_views):
    grey = tone.tone_map(np.array([[0.18, 0.18, 0.18]]), curve)
    assert tone.to_uint8(grey).tolist() == [[MIDDLE_GREY_CODE[curve]] * 3]
    assert np.ptp(grey) < 1e-3  # grey stays grey
    black = tone.tone_map(np.zeros((1, 3)), curve)
    assert black.max() < 1e-3 and tone.to_uint8(black).max() == 0
    bright = tone.tone_map(np.array([[1e3, 1e3, 1e3], [1e3, 0.0, 0.0], [np.inf, np.nan, -np.inf]]), curve)
    assert np.isfinite(bright).all() and bright.max() <= 1.0 and bright.min() >= 0.0
    assert tone.to_uint8(bright[0]).tolist() == [255, 255, 255]


@pytest.mark.parametrize("curve", TONE_CURVES)
def test_monotonic_on_a_grey_ramp(curve, blender_views):
    ramp = np.geomspace(1e-6, 1e4, 2000)[:, None].repeat(3, axis=1)
    out = tone.tone_map(ramp, curve)
    assert np.all(np.diff(out, axis=0) >= -1e-6)
    assert out[0].max() < 0.01 and out[-1].min() > 0.99


@pytest.mark.parametrize("curve", TONE_CURVES)
@pytest.mark.parametrize("shape", [(240, 320, 3), (7, 3), (3,)])
def test_shapes_and_dtypes_are_kept(curve, shape, blender_views):
    linear = np.random.default_rng(1).uniform(0, 4, shape)
    for dtype in (np.float32, np.float64):
        out = tone.tone_map(linear.astype(dtype), curve)
        assert out.shape == shape and out.dtype == np.float32 and out.flags.c_contiguous
        assert tone.to_uint8(out).shape == shape and tone.to_uint8(out).dtype == np.uint8


def test_bad_curve_and_bad_shape_say_what_is_allowed():
    with pytest.raises(ValueError, match=r"'aces' is not a tone curve; allowed: \['standard', 'agx', 'filmic'\]"):
        tone.tone_map(np.zeros((2, 2, 3)), "aces")
    with pytest.raises(ValueError, match=r"3 channels.*\(2, 2, 4\)"):
        tone.tone_map(np.zeros((2, 2, 4)), "standard")


def test_describe_names_the_steps_and_the_config(blender_views):
    agx = tone.describe("agx")
    assert "Blender view 'AgX', display 'sRGB', look None" in agx[0] and "config.ocio" in agx[0]
    assert any("AgX_Base_sRGB.cube" in s and "tetrahedral" in s for s in agx)
    assert any("fit [-12.4739, 12.5261]" in s for s in agx)
    filmic = tone.describe("filmic")
    assert any("filmic_desat_33.cube" in s for s in filmic) and any("filmic_to_0-70_1-03.spi1d" in s for s in filmic)
    assert tone.describe("standard")[-1] == "IEC 61966-2-1 sRGB encoding"


def test_missing_blender_files_are_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.delenv("OCIO", raising=False)
    monkeypatch.setattr(tone, "_bpy_datafiles", lambda: tmp_path / "no-bpy")
    monkeypatch.setattr(sys, "executable", str(tmp_path / "a" / "b" / "python"))
    with pytest.raises(FileNotFoundError, match=r"camera.tone 'agx' needs Blender's colour management files"):
        tone.tone_map(np.zeros((1, 3)), "agx")
    monkeypatch.setenv("OCIO", str(tmp_path / "missing.ocio"))
    with pytest.raises(FileNotFoundError, match=r"OCIO=.*missing.ocio is not a file"):
        tone.tone_map(np.zeros((1, 3)), "filmic")


# ---------------------------------------------------------------------------- a miniature config.ocio
MINI_CONFIG = """ocio_profile_version: 2
search_path: "luts"
roles:
  reference: Linear XYZ
  scene_linear: Linear Two
default_view_transform: Plain
displays:
  sRGB:
    - !<View> {name: AgX, view_transform: Log Look, display_colorspace: Screen}
    - !<View> {name: Filmic, colorspace: Old Style}
view_transforms:
  - !<ViewTransform>
    name: Plain
    from_scene_reference: !<MatrixTransform> {matrix: [0.5, 0, 0, 0, 0, 0.5, 0, 0, 0, 0, 0.5, 0, 0, 0, 0, 1]}
  - !<ViewTransform>
    name: Log Look
    from_scene_reference: !<GroupTransform>
      children:
        - !<ColorSpaceTransform> {src: Linear XYZ, dst: scene_linear}
        - !<AllocationTransform> {allocation: lg2, vars: [-8, 4]}
        - !<FileTransform> {src: rotate.cube, interpolation: tetrahedral}
        - !<FileTransform> {src: ramp.spi1d, interpolation: linear}
display_colorspaces:
  - !<ColorSpace>
    name: Screen
    from_display_reference: !<ExponentTransform> {value: 2, direction: inverse}
  - !<ColorSpace>
    name: Old Style
    from_reference: !<GroupTransform>
      children:
        - !<AllocationTransform> {allocation: uniform, vars: [0, 2]}
        - !<FileTransform> {src: rotate.cube, interpolation: linear}
colorspaces:
  - !<ColorSpace>
    name: Linear XYZ
  - !<ColorSpace>
    name: Linear Two
    aliases: [two]
    from_scene_reference: !<MatrixTransform> {matrix: [2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1]}
"""


def _write_mini_config(folder: Path) -> Path:
    (folder / "luts").mkdir()
    n = 5  # out = (g, b, r): an affine LUT both interpolations reproduce exactly; red varies fastest
    b, g, r = np.meshgrid(*[np.linspace(0, 1, n)] * 3, indexing="ij")
    rows = np.stack([g, b, r], axis=-1).reshape(-1, 3)
    cube = 'TITLE "rotate"\n# a comment\nLUT_3D_SIZE 5\n' + "\n".join(" ".join(f"{v:.6f}" for v in row) for row in rows)
    (folder / "luts" / "rotate.cube").write_text(cube + "\n")
    ramp = np.linspace(0.0, 0.5, 11)  # y = x / 2 over From 0 1
    (folder / "luts" / "ramp.spi1d").write_text(
        "Version 1\nFrom 0.0 1.0\nLength 11\nComponents 1\n{\n" + "\n".join(f"  {v}" for v in ramp) + "\n}\n"
    )
    path = folder / "config.ocio"
    path.write_text(MINI_CONFIG)
    return path


def test_the_graph_interpreter_on_a_miniature_config(monkeypatch, tmp_path):
    """Roles, aliases, scene/display reference bridging, v2 views and a v1-style view colour space,
    lg2 / uniform allocations, tetrahedral and trilinear .cube, .spi1d and an inverse exponent, with
    answers in closed form. $OCIO points tone at the config, as it points Blender."""
    monkeypatch.setenv("OCIO", str(_write_mini_config(tmp_path)))
    linear = np.random.default_rng(3).uniform(0.001, 1.5, (50, 3))
    # AgX here: scene_linear (= 2 x XYZ) -> XYZ -> scene_linear again, lg2 [-8, 4], rotate, ramp, sqrt
    t = np.clip((np.log2(linear) + 8) / 12, 0, 1)
    np.testing.assert_allclose(tone.tone_map(linear, "agx"), np.sqrt(t[:, [1, 2, 0]] / 2), atol=2e-6)
    # Filmic here: display colour space Old Style seen from scene_linear: / 2 to XYZ, x 0.5 by the default
    # view transform to the display reference, fit [0, 2], rotate (trilinear)
    np.testing.assert_allclose(tone.tone_map(linear, "filmic"), np.clip(linear / 8, 0, 1)[:, [1, 2, 0]], atol=2e-6)
    assert "rotate.cube (5^3 3D LUT, trilinear)" in tone.describe("filmic")


def test_unsupported_transforms_are_named(monkeypatch, tmp_path):
    path = _write_mini_config(tmp_path)
    path.write_text(MINI_CONFIG.replace("!<ExponentTransform> {value: 2, direction: inverse}", "!<CDLTransform> {}"))
    monkeypatch.setenv("OCIO", str(path))
    with pytest.raises(ValueError, match=r"OCIO CDLTransform is not implemented by generator.imaging.tone"):
        tone.tone_map(np.zeros((1, 3)), "agx")


# ------------------------------------------------------------------------------- against Blender
def _test_image() -> np.ndarray:
    """64x64 linear Rec.709 values: a grey ramp to 100 (0 and 0.18 included), saturated primaries and
    secondaries from 1e-3 to 100, random HDR colours, and slightly negative (out-of-gamut) values."""
    rng = np.random.default_rng(2026)
    grey = np.concatenate([[0.0, 0.18], np.geomspace(1e-4, 100, 1022)])[:, None].repeat(3, 1)
    hues = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 0.3, 0.05], [0.1, 0.4, 1]])
    saturated = hues[np.arange(1024) % 8] * np.geomspace(1e-3, 100, 1024)[:, None]
    colours = rng.uniform(0, 1, (1024, 3)) ** 3 * np.geomspace(0.01, 100, 1024)[:, None]
    negative = rng.uniform(-0.05, 2.0, (1024, 3))
    return np.concatenate([grey, saturated, colours, negative]).reshape(64, 64, 3).astype(np.float32)


def _blender_render(bpy, linear: np.ndarray, view: str, path: Path) -> np.ndarray:
    """Blender's colour management on `linear`: a float image in Linear Rec.709 saved through the view
    as an 8-bit PNG by image.save_render (no dither, look None, exposure 0, gamma 1, display sRGB)."""
    h, w, _ = linear.shape
    scene = bpy.data.scenes.new("opacify_tone_test")
    image = bpy.data.images.new("opacify_tone_test", w, h, alpha=False, float_buffer=True)
    try:
        image.colorspace_settings.name = "Linear Rec.709"
        rgba = np.concatenate([linear, np.ones((h, w, 1), np.float32)], axis=2)[::-1]  # Blender: bottom row first
        image.pixels.foreach_set(rgba.ravel())
        scene.display_settings.display_device = "sRGB"
        scene.view_settings.view_transform = view
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        scene.render.dither_intensity = 0.0
        settings = scene.render.image_settings
        settings.file_format, settings.color_depth, settings.color_mode = "PNG", "8", "RGB"
        image.save_render(str(path), scene=scene)
    finally:
        bpy.data.images.remove(image)
        bpy.data.scenes.remove(scene)
    return codecs.decode_png(path.read_bytes())


@pytest.mark.render
@pytest.mark.parametrize("curve", TONE_CURVES)
def test_matches_blenders_colour_management(curve, tmp_path):
    bpy = pytest.importorskip("bpy")
    linear = _test_image()
    blender = _blender_render(bpy, linear, BLENDER_VIEW[curve], tmp_path / f"{curve}.png").astype(int)
    ours = tone.to_uint8(tone.tone_map(linear, curve)).astype(int)
    diff = np.abs(ours - blender)
    print(
        f"\n{curve} vs Blender {bpy.app.version_string}: max {diff.max()}, mean {diff.mean():.5f}, "
        f"off by 1: {np.mean(diff == 1):.4%}, off by >1: {np.mean(diff > 1):.4%}"
    )
    assert blender[0, 1].tolist() == [MIDDLE_GREY_CODE[curve]] * 3  # Blender's middle grey, as the fast tier says
    assert np.mean(diff <= 1) >= 0.99 and diff.max() <= 2
