"""What a recipe can draw from, as plain data: the built-in catalog and, given a recipe, its own
folders with what they hold. `opacify assets list` prints it (a table, or JSON with --json)."""

from __future__ import annotations

import typing
from pathlib import Path

import yaml

from generator.recipe import OPAQUE_PARTS, VESSEL_KINDS, ContainerSettings, Distractors, Recipe
from generator.scene.objects import meshes
from generator.scene.set import environments, pbr, surfaces


class CatalogError(ValueError):
    """A shipped catalog file that is missing or malformed; the message names the file."""


def material_families() -> dict[str, dict]:
    """name -> {description, covers} of the procedural families (assets/materials.yaml, read by
    generator.scene.set.surfaces, the loader scenes use)."""
    try:
        families = surfaces.families()
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
        raise CatalogError(
            f"{surfaces.LIBRARY}: cannot read the material families ({type(err).__name__}: {err})"
        ) from None
    return {name: {"description": f.description, "covers": list(f.covers)} for name, f in families.items()}


def _literal_choices(model, field: str) -> list[str]:
    """The values of a `list[Literal[...]]` recipe field, read from the model so the catalog follows it."""
    (literal,) = typing.get_args(model.model_fields[field].annotation)
    return list(typing.get_args(literal))


def builtin() -> dict:
    """What every recipe can draw from without user files."""
    return {
        "material_families": material_families(),
        "vessel_kinds": list(VESSEL_KINDS),
        "decorations": list(OPAQUE_PARTS),
        "distractor_shapes": _literal_choices(Distractors, "shapes"),
        "container_kinds": _literal_choices(ContainerSettings, "kinds"),
        "blender_hdris": [environments.catalog_reference(p) for p in environments.blender_hdris()],
    }


def recipe_folders(recipe: Recipe) -> list[dict]:
    """The recipe's user folders (already absolute after loading), each with the field that names it
    and how many usable assets it holds. `surfaces.pbr_folders` counts when the recipe model has it."""
    surfaces = getattr(recipe, "surfaces", None)
    fields = [
        ("environment.folders", "hdri", recipe.environment.folders),
        ("transparent.mesh_folders", "mesh", recipe.transparent.mesh_folders),
        ("surfaces.pbr_folders", "pbr", getattr(surfaces, "pbr_folders", None) or []),
    ]
    return [
        {"field": f"{name}.{i}", "kind": kind, "path": str(folder), "count": _count(kind, Path(folder))}
        for name, kind, folders in fields
        for i, folder in enumerate(folders)
    ]


def _count(kind: str, folder: Path) -> int:
    if kind == "hdri":
        return len(environments.folder_hdris([folder]))
    if kind == "mesh":
        try:
            return len(meshes.list_mesh_files(folder))
        except meshes.MeshError:  # missing or empty: 0 to draw from (`assets check` says why)
            return 0
    return len(pbr.find_sets(folder)[0])


def catalog(recipe: Recipe | None = None) -> dict:
    """The built-in catalog, plus `recipe_folders` when a recipe is given."""
    data = builtin()
    if recipe is not None:
        data["recipe_folders"] = recipe_folders(recipe)
    return data
