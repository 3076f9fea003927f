"""The docs a user learns from stay in step with the code."""

from pathlib import Path

from generator import docgen

ROOT = Path(__file__).resolve().parents[1]


def test_recipe_reference_is_up_to_date():
    assert (ROOT / "docs" / "recipe-reference.md").read_text() == docgen.generate(), (
        "docs/recipe-reference.md is stale: run `make docs`"
    )


def test_reference_lists_every_field():
    text = docgen.generate()
    for path in (
        "render.width",
        "camera.distance",
        "transparent.decorations",
        "transparent.classes.<name>.ior",
        "environment.folders",
        "opaque_target.color",
        "views_per_scene",
    ):
        assert f"`{path}`" in text
