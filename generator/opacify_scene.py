"""'Opacify this scene' (the add-on's button): the user's open Blender scene -> one more dataset sample.

generator.render.cycles.user_scene reads the scene and renders it; this module records the sample
with the dataset layer's own writers: one shard per click (`shards/user-{index}.tar`, so each click
appends atomically), then the manifest and the recipe state. Runs inside Blender (imports bpy): it
sits in the top layer with the other in-Blender entry, generator.blender_entry.
"""

from __future__ import annotations

from pathlib import Path

from generator.dataset.encode import encode_sample
from generator.dataset.layout import STATE
from generator.dataset.manifest import write_manifest, write_recipe_state
from generator.dataset.plan import ShardPlan
from generator.dataset.shards import write_shard
from generator.recipe import DEFAULT_OUTPUTS, Recipe
from generator.render.base import RawRender
from generator.render.cycles.user_scene import render_user_scene
from generator.scene.description import Camera, SceneDescription

SPLIT = "user"


def opacify_scene(
    user_scene, out: str | Path, *, metal_color=(0.8, 0.8, 0.8), metal_roughness=0.25, samples: int = 64, seed: int = 0
) -> str:
    """Render the open scene's pair + labels from its camera into the dataset at `out`; returns the key."""
    root = Path(out)
    desc, raw = render_user_scene(
        user_scene,
        root,
        _next_index(root),
        metal_color=metal_color,
        metal_roughness=metal_roughness,
        samples=samples,
        seed=seed,
    )
    _write_sample(root, user_recipe(desc.camera), desc, raw)
    return desc.key


def user_recipe(camera: Camera) -> Recipe:
    """The recipe recorded for a dataset of user-scene samples (outputs and size; nothing sampled)."""
    return Recipe(
        name="opacify_scene",
        split=SPLIT,
        samples_per_shard=1,
        outputs=list(DEFAULT_OUTPUTS),
        render={"width": camera.width, "height": camera.height},
    )


def _next_index(root: Path) -> int:
    records = sorted((root / STATE / "shards").glob(f"{SPLIT}-*.json")) if root.exists() else []
    return len(records)


def _write_sample(root: Path, recipe: Recipe, desc: SceneDescription, raw: RawRender) -> None:
    members = encode_sample(recipe, desc, raw, dict(raw.timings), {"renderer": "cycles", "origin": "user_scene"})
    write_shard(root, ShardPlan(SPLIT, desc.index, (desc.index,), 1), [{"__key__": desc.key, **members}], [])
    plans = [ShardPlan(SPLIT, i, (i,), 1) for i in range(desc.index + 1)]
    write_manifest(root, recipe.model_copy(update={"samples": len(plans)}), plans, {"origin": "opacify this scene"})
    write_recipe_state(root, recipe)
