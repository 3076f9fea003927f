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


def _readme_layers() -> list[set[str]]:
    """The Layout table of the README: per row, the module names of its first column."""
    import re

    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Layout") :].split("\n## ")[0]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    return [{m.removesuffix(".py").strip("/") for m in re.findall(r"`([^`]+)`", row.split(" | ")[0])} for row in rows]


def test_readme_layout_matches_the_layers_contract_and_the_tree():
    """README's Layout table, pyproject's layers contract and generator/'s tree name the same layers,
    in the same order."""
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c for c in config if c["name"] == "pipeline layers")["layers"]
    contract = [{m.strip().removeprefix("generator.") for m in layer.split("|")} for layer in layers]
    assert _readme_layers() == contract
    tree = {p.stem for p in (ROOT / "generator").iterdir() if p.suffix == ".py" or (p / "__init__.py").is_file()}
    assert tree - {"__init__"} == set().union(*contract), "a module of generator/ is in no layer"


def test_the_cli_docstring_names_every_command():
    import generator.cli
    from generator.cli.app import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    named = set(generator.cli.__doc__.split(":", 1)[1].split("(", 1)[0].replace(",", " ").split())
    assert named == set(commands)
