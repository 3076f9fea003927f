"""manifest.json (what readers trust: the recipe, software versions, the finished shards, failures) and
the resume state DIR/.opacify/recipe.json (the recipe and the fingerprint a later run must match)."""

from __future__ import annotations

import functools
import hashlib
import json
import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from generator import __version__
from generator.dataset import integrity, layout
from generator.dataset.members import member_names
from generator.dataset.plan import ShardPlan
from generator.dataset.target import Target
from generator.recipe import Recipe
from generator.storage import DatasetError

MAX_IMAGE_SIDE = 8192  # recipe render.width / height allow no more
MANIFEST_FIELDS = ("recipe", "members", "shards", "samples", "planned_samples", "complete", "failures")
SHARD_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*\.tar")


def recipe_fingerprint(recipe: Recipe) -> str:
    """What must match to resume into an existing folder (the sample count may grow)."""
    data = recipe.model_dump(mode="json", exclude={"samples"})
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def recipe_state(recipe: Recipe) -> dict:
    """The content of DIR/.opacify/recipe.json: the recipe a later run must match to resume (and rebuilds use)."""
    return {"fingerprint": recipe_fingerprint(recipe), "recipe": recipe.model_dump(mode="json")}


def write_recipe_state(root: Path, recipe: Recipe) -> None:
    layout.write_json_atomic(Path(root) / layout.RECIPE_STATE, recipe_state(recipe))


def read_recipe_state(out: str | Path | Target) -> dict | None:
    """DIR/.opacify/recipe.json (None: a new dataset); a damaged one is one DatasetError line saying how to
    write it again."""
    target = Target.of(out)
    try:
        data = target.read_bytes(layout.RECIPE_STATE)
    except FileNotFoundError:
        return None
    return layout.parse_state(
        data,
        target.location(layout.RECIPE_STATE),
        f"write it again from the recipe the dataset was made with: opacify verify {target.name} "
        "--rebuild-manifest --recipe RECIPE",
        lambda v: isinstance(v, dict) and isinstance(v.get("fingerprint"), str) and isinstance(v.get("recipe"), dict),
    )


def software_versions() -> dict:
    """Versions of the packages that shape a sample (a fresh copy; looked up once per process)."""
    return dict(_software_versions())


@functools.lru_cache(maxsize=1)
def _software_versions() -> tuple[tuple[str, str | None], ...]:
    # importlib.metadata scans site-packages on every call: not per sample
    out = [("opacify", __version__)]
    for pkg in ("bpy", "mitsuba", "numpy", "trimesh", "webdataset", "OpenEXR"):
        try:
            out.append((pkg, version(pkg)))
        except PackageNotFoundError:
            out.append((pkg, None))
    return tuple(out)


def build_manifest(
    recipe: Recipe, plans: list[ShardPlan], records: list[dict | None], extra: dict | None = None
) -> dict:
    """The manifest of `plans` from their shard records (one per plan, None = not done)."""
    done = [r for r in records if r is not None]
    return {
        "format": "opacify-webdataset/1",
        "recipe": recipe.model_dump(mode="json"),
        "recipe_fingerprint": recipe_fingerprint(recipe),
        "versions": software_versions(),
        "members": member_names(recipe),
        "planned_samples": sum(len(p.indices) for p in plans),
        "samples": sum(r["count"] for r in done),
        "complete": len(done) == len(plans),
        "shards": [{k: r[k] for k in ("name", "path", "count", "sha256", "bytes", "keys")} for r in done],
        "failures": [f for r in done for f in r["failures"]],
        # objects left out of scenes: broken user meshes (with their path) or no room on the table
        "dropped": sorted({d for r in done for d in r.get("dropped", [])}),
        **(extra or {}),
    }


def write_manifest(
    root: Path,
    recipe: Recipe,
    plans: list[ShardPlan],
    extra: dict | None = None,
    records: list[dict | None] | None = None,
) -> dict:
    """DIR/manifest.json from the shard records (those in DIR, or `records`: one per plan, None = not done)."""
    records = Target(root).records(plans) if records is None else records
    manifest = build_manifest(recipe, plans, records, extra)
    layout.write_json_atomic(Path(root) / "manifest.json", manifest)
    return manifest


def read_manifest(out: str | Path | Target) -> dict:
    """The manifest of the dataset at `out` (a folder, a URL or a Target), checked (parse_manifest)."""
    target = Target.of(out)
    try:
        data = target.read_bytes("manifest.json")
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        raise FileNotFoundError(f"no dataset at {target.name}: {target.location('manifest.json')} is missing") from None
    return parse_manifest(data, target.location("manifest.json"))


def member_cap_of(manifest: dict) -> int:
    """The member size cap (integrity.member_cap) of a dataset: from its recipe's image size, the size
    every meta.json states; a manifest that does not say gets the cap of the largest size allowed."""
    render = manifest.get("recipe", {}).get("render", {}) if isinstance(manifest.get("recipe"), dict) else {}
    w, h = (render.get(k) if isinstance(render, dict) else None for k in ("width", "height"))
    sane = all(isinstance(v, int) and 0 < v <= MAX_IMAGE_SIDE for v in (w, h))
    return integrity.member_cap(w, h) if sane else integrity.member_cap(MAX_IMAGE_SIDE, MAX_IMAGE_SIDE)


def parse_manifest(data: bytes, where) -> dict:
    """manifest.json's content, checked: strict JSON, the fields readers use, safe shard names and
    keys. DatasetError (one line naming `where`) otherwise."""
    hint = "rebuild it from the shards: opacify verify DIR --rebuild-manifest"
    try:
        manifest = integrity.strict_json(data)
    except ValueError as err:
        raise DatasetError(f"{where} is not valid JSON ({type(err).__name__}: {str(err)[:120]}); {hint}") from None
    if not isinstance(manifest, dict) or any(f not in manifest for f in MANIFEST_FIELDS):
        missing = [f for f in MANIFEST_FIELDS if not isinstance(manifest, dict) or f not in manifest]
        raise DatasetError(f"{where} lacks the fields {missing}; {hint}")
    for shard in manifest["shards"]:
        if (
            not isinstance(shard, dict)
            or not SHARD_NAME.fullmatch(str(shard.get("name")))
            or shard.get("path") != f"shards/{shard.get('name')}"
        ):
            raise DatasetError(
                f"{where}: shard entry {str(shard)[:120]} is not {{name: <split>-<n>.tar, path: shards/<name>, ...}}"
            )
        for key in shard.get("keys", []):
            integrity.check_key(key, f"{where}: shard {shard['name']}")
    return manifest
