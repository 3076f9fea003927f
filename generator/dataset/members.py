"""The member catalog: which tar members (files) each recipe output gives every sample."""

from __future__ import annotations

from generator.dataset.integrity import member_cap
from generator.recipe import Recipe

OUTPUT_MEMBERS = {
    "transparent": ["transparent.png"],
    "opaque": ["opaque.png"],
    "mask_obj": ["mask_obj.png"],
    "mask_tr": ["mask_tr.png"],
    "depth": ["depth.exr"],
    "normal": ["normal.exr"],
    "stokes": ["stokes.exr", "polarizers.exr", "dolp.exr", "aolp.exr"],
    "plane_distance": ["plane_distance.exr"],
    "depth_raw": ["depth_raw.png"],
    "per_object": ["per_object_depth.exr", "per_object_mask.exr"],
    "augmented": ["augmented.png"],
    "mask_content": ["mask_content.png"],
    "depth_content": ["depth_content.exr"],
    "depth_empty": ["depth_empty.exr"],
}


def member_names(recipe: Recipe, outputs=None) -> list[str]:
    """Members every sample of this recipe must have (of `outputs`, default all the recipe's)."""
    outputs = recipe.outputs if outputs is None else outputs
    names = [m for o in outputs for m in OUTPUT_MEMBERS[o]] + ["meta.json"]
    if recipe.render.linear_exr:
        names += [f"{o}.exr" for o in ("transparent", "opaque") if o in outputs]
    if "stokes" in outputs and recipe.polarization.mosaic:
        names.append("pol_raw.exr")
    return sorted(names)


def recipe_member_cap(recipe: Recipe) -> int:
    """The largest member a sample of this recipe may hold (integrity.member_cap of its image size)."""
    return member_cap(recipe.render.width, recipe.render.height)
