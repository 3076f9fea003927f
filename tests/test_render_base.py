"""The renderer registry and capabilities (generator.render.base): pure, no engine loads in this process."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import tiny_recipe

from generator.render import base


class FakeRenderer:
    """Registered under test names: renders nothing, records how it was made."""

    capabilities = frozenset({base.LABELS, base.RGB_PAIR})
    device_used = "cpu"

    def __init__(self, root, **options):
        self.root, self.options = root, options

    def render(self, desc, needs):
        return needs

    def close(self):
        pass


class FakePolarizer(FakeRenderer):
    capabilities = frozenset({base.STOKES})


@pytest.fixture
def fakes(monkeypatch):
    monkeypatch.setitem(base.RENDERERS, "fake", f"{__name__}:FakeRenderer")
    monkeypatch.setitem(base.RENDERERS, "fake_polarizer", f"{__name__}:FakePolarizer")


@pytest.mark.slow
def test_importing_the_registry_loads_no_engine():
    code = (
        "import sys, generator.render.base as b, generator.run.worker; "
        "assert not {'bpy', 'mitsuba', 'drjit'} & set(sys.modules), sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registry_names_importable_classes():
    for name, target in base.RENDERERS.items():
        module, _, cls = target.partition(":")
        assert module.startswith("generator.render.") and cls, (name, target)


def test_create_passes_root_and_options(fakes, tmp_path):
    renderer = base.create("fake", tmp_path, threads=2, device="cpu")
    assert isinstance(renderer, FakeRenderer) and isinstance(renderer, base.Renderer)
    assert renderer.root == tmp_path and renderer.options == {"threads": 2, "device": "cpu"}


def test_unknown_renderer_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"unknown renderer 'eevee'; allowed: cycles, mitsuba"):
        base.create("eevee", ".")


@pytest.mark.parametrize(
    "outputs, sensor, expected",
    [
        (["transparent", "mask_obj"], "rule", {base.LABELS}),
        (["transparent", "opaque"], "rule", {base.LABELS, base.RGB_PAIR}),
        (["transparent", "depth_raw"], "rule", {base.LABELS, base.DEPTH_BEHIND}),
        (["transparent", "depth_raw"], "stereo", {base.LABELS, base.IR_PAIR}),
        (["transparent", "opaque", "stokes"], "rule", {base.LABELS, base.RGB_PAIR, base.STOKES}),
    ],
)
def test_needs_of_recipe(outputs, sensor, expected):
    recipe = tiny_recipe(outputs=outputs, sensor_depth={"model": sensor})
    assert base.needs_of(recipe) == frozenset(expected)


def test_capabilities_of_configured_renderers(fakes):
    base.check_capabilities({base.LABELS, base.RGB_PAIR}, ["fake"])
    base.check_capabilities({base.LABELS, base.STOKES}, ["fake", "fake_polarizer"])


def test_missing_capability_names_it_and_what_asks_for_it(fakes):
    with pytest.raises(ValueError) as err:
        base.check_capabilities({base.LABELS, base.IR_PAIR, base.STOKES}, ["fake"])
    message = str(err.value)
    assert "ir_pair (outputs: depth_raw with sensor_depth.model stereo)" in message
    assert "stokes (outputs: stokes)" in message
    assert "no configured renderer (fake)" in message and "labels" not in message


@pytest.mark.slow
def test_cycles_and_mitsuba_declare_what_the_recipes_need():
    """Every capability a recipe can ask for is declared by Cycles or Mitsuba (as the Worker configures them)."""
    code = (
        "from generator.render import base; "
        "base.check_capabilities(base.CAPABILITIES, ['cycles', 'mitsuba']); "
        "assert base.STOKES not in base.renderer_class('cycles').capabilities"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


class PickyPolarizer(FakePolarizer):
    @staticmethod
    def preflight(recipe):
        if recipe.polarization.spectral:
            raise RuntimeError("no spectral variant here")
        return "fake_mono_polarized"


def test_preflight_asks_the_renderer_class_before_any_render(monkeypatch):
    monkeypatch.setitem(base.RENDERERS, "picky", f"{__name__}:PickyPolarizer")
    monkeypatch.setitem(base.RENDERERS, "fake", f"{__name__}:FakeRenderer")
    recipe = tiny_recipe()
    assert base.preflight("picky", recipe) == "fake_mono_polarized"
    assert base.preflight("fake", recipe) is None  # no check declared: nothing to say
    spectral = recipe.model_copy(update={"polarization": recipe.polarization.model_copy(update={"spectral": True})})
    with pytest.raises(RuntimeError, match="no spectral variant"):
        base.preflight("picky", spectral)
