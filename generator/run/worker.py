"""One long-lived renderer process: renders the samples of shards, with retries, into staging.

The renderers are created by name from the registry (generator.render.base), so this module stays
bpy-free until a worker starts.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from generator.dataset import shards
from generator.dataset.encode import encode_sample
from generator.dataset.members import recipe_member_cap
from generator.dataset.plan import ShardPlan, plan_keys
from generator.dataset.staging import Staging, restage_existing
from generator.dataset.target import Target
from generator.imaging import tone
from generator.labels.inpaint import load_inpainter
from generator.recipe import Recipe, RecipeError
from generator.render import base as render_base
from generator.render.base import STOKES, Renderer
from generator.scene.assets import DatasetStore
from generator.scene.sampling import SceneBuild, describe, sample_scene
from generator.scene.set import environments
from generator.storage import DISK_ERRNOS

Progress = Callable[[dict], None]

POLARIZER = "mitsuba"  # the registered renderer that renders `stokes` next to the main one


def make_renderer(name: str, root: Path, recipe: Recipe, threads: int) -> Renderer:
    """The main renderer (`name` in the registry) with the recipe's device and sensor settings."""
    return render_base.create(
        name, root, threads=threads, device=recipe.render.device, sensor_depth=recipe.sensor_depth
    )


def make_polarizer(recipe: Recipe, root: Path) -> Renderer:
    """The Mitsuba adapter for `stokes` (imported only when asked for)."""
    p = recipe.polarization
    return render_base.create(
        POLARIZER,
        root,
        spectral=p.spectral,
        spp=p.samples,
        max_depth=p.max_depth,
        device=recipe.render.device,
        preference=p.variant,
    )


def check_polarization(recipe: Recipe) -> str | None:
    """Fail before any render when `stokes` is asked for and no polarized variant loads."""
    if "stokes" not in recipe.outputs:
        return None
    return render_base.preflight(POLARIZER, recipe)


def check_environments(recipe: Recipe) -> None:
    """Fail before any render when the recipe's HDRI folders hold no usable file (each one left out
    warns, naming it: generator.scene.set.environments.folder_hdris)."""
    e = recipe.environment
    if not e.folders or e.folder_weight <= 0 or environments.folder_hdris(e.folders):
        return
    skipped = environments.skipped_hdris(e.folders)
    why = f"; skipped {len(skipped)}: " + "; ".join(f"{p}: {r}" for p, r in skipped[:3]) if skipped else ""
    raise RecipeError(
        "<recipe>",
        [("environment.folders", [str(f) for f in e.folders], f"folders holding a decodable .hdr/.exr file{why}")],
    )


def check_tone(recipe: Recipe) -> None:
    """Fail before any render when the tone curve needs Blender's OCIO config ($OCIO, or the one bpy
    ships) and that does not load: otherwise every sample would render, fail and retry."""
    curve = recipe.camera.tone
    if curve == "standard":
        return
    try:
        tone.describe(curve)
    except Exception as err:  # noqa: BLE001 - a foreign config fails in any way its parser does
        config = os.environ.get("OCIO")
        where = f"OCIO={config}" if config else "bpy's config.ocio"
        reason = " ".join(str(err).split())[:160]
        raise RecipeError(
            "<recipe>",
            [("camera.tone", curve, f"a tone curve whose OCIO config loads ({where}: {type(err).__name__}: {reason})")],
        ) from None


def check_inpainter(recipe: Recipe) -> None:
    """Fail before any render when `augmented` is asked for with a hook that is not a usable
    function(image, mask) (`opacify validate` runs the same check)."""
    if "augmented" in recipe.outputs:
        try:
            load_inpainter(recipe.augment.inpainter, recipe.augment.radius_px)
        except ValueError as err:
            reason = str(err).removeprefix(f"augment.inpainter {recipe.augment.inpainter!r}: ")
            raise RecipeError("<recipe>", [("augment.inpainter", recipe.augment.inpainter, reason)]) from None


@dataclass(frozen=True)
class WorkerSpec:
    """What every kind of worker is built from, in one picklable value: the single-process run, a
    pool process (its initializer's argument) and a Ray actor all call `build`. The recipe travels as
    JSON (the validated model, re-validated on the other side)."""

    recipe_json: str
    root: str
    renderer: str = "cycles"
    threads: int = 0
    publish: str | None = None  # an fsspec URL each finished shard is published to
    recycle_after: int = 0
    run_id: dict | None = None

    def build(self, alive: Callable[[], bool] | None = None) -> Worker:
        return Worker(
            Recipe.model_validate_json(self.recipe_json),
            Path(self.root),
            self.renderer,
            self.threads,
            publish=self.publish,
            recycle_after=self.recycle_after,
            run_id=self.run_id,
            alive=alive,
        )


class Worker:
    """Renders shards in one long-lived process: the renderer is created once (and again every
    `recycle_after` renders, when set). With `publish` (an fsspec URL) each finished shard goes there."""

    def __init__(
        self,
        recipe: Recipe,
        root: Path,
        renderer: str = "cycles",
        threads: int = 0,
        *,
        publish: str | None = None,
        recycle_after: int = 0,
        run_id: dict | None = None,
        alive: Callable[[], bool] | None = None,
    ):
        self.recipe, self.root = recipe, Path(root)
        self.run_id = run_id  # the run this worker renders for, in its in-flight markers (Staging.begin)
        self.alive = alive  # a pool worker's check that its parent still lives (see _die_with_parent)
        self.store = DatasetStore(self.root)
        self.renderer_name, self.threads = renderer, threads or recipe.render.threads
        self.recycle_after, self._renders = recycle_after, 0
        self.target = Target(publish) if publish else None
        self.needs = render_base.needs_of(recipe)  # what the outputs ask of the renderers
        render_base.check_capabilities(self.needs, [renderer, *([POLARIZER] if STOKES in self.needs else [])])
        self._build: SceneBuild | None = None
        self._start_renderers()

    def _start_renderers(self) -> None:
        self.renderer = make_renderer(self.renderer_name, self.root, self.recipe, self.threads)
        self.renderer_info = {"renderer": self.renderer_name, "device_used": self.renderer.device_used}
        self.polarizer = make_polarizer(self.recipe, self.root) if STOKES in self.needs else None

    def _recycle_if_due(self) -> None:
        """--recycle-after N: fresh renderers (Cycles resets Blender to factory settings) after N renders,
        so what a long-lived Blender session accumulates stays bounded. A sample depends only on its
        seeds, not on the session that rendered it: outputs are unchanged."""
        if self.recycle_after and self._renders >= self.recycle_after:
            self.close()
            self._start_renderers()
            self._renders = 0
        self._renders += 1

    def scene(self, scene_index: int) -> SceneBuild:
        if self._build is None or self._build.scene_index != scene_index:
            self._build = sample_scene(self.recipe, scene_index, self.store)
        return self._build

    def render_sample(self, scene_index: int, view_index: int) -> tuple[str, dict[str, bytes]]:
        self._recycle_if_due()
        t0 = time.perf_counter()
        desc = describe(self.recipe, self.scene(scene_index), view_index)
        t1 = time.perf_counter()
        raw = self.renderer.render(desc, self.needs & self.renderer.capabilities)
        t2 = time.perf_counter()
        polar = self.polarizer.render(desc, self.needs & self.polarizer.capabilities) if self.polarizer else None
        t3 = time.perf_counter()
        timings = {"sample_s": t1 - t0, **raw.timings, "render_s": t2 - t1, "mitsuba_s": t3 - t2}
        members = encode_sample(self.recipe, desc, raw, timings, self.renderer_info, polar)
        return desc.key, members

    def run_shard(self, shard: ShardPlan, progress: Progress | None = None) -> dict:
        staging = Staging(self.root, shard)
        if self.target is not None:
            self.target.fetch_shard(self.root, shard)
        restage_existing(self.root, shard, staging, recipe_member_cap(self.recipe))
        keys = plan_keys(shard)
        for index, key in zip(shard.indices, keys, strict=True):
            scene_index, view_index = divmod(index, self.recipe.views_per_scene)
            if staging.done(key):
                _emit(progress, {"event": "sample", "key": key, "resumed": True})
                continue
            self._render_with_retries(staging, index, scene_index, view_index, key, progress)
        samples = staging.samples(keys)
        self._exit_if_orphaned()
        record = shards.write_shard(self.root, shard, samples, staging.failures(keys))
        if self.target is not None:
            self.target.publish_shard(self.root, record, samples)
        staging.remove()
        _emit(progress, {"event": "shard", "name": record["name"], "count": record["count"]})
        return record

    def _render_with_retries(self, staging, index, scene_index, view_index, key, progress) -> None:
        """Render one sample, `recipe.retries` re-tries; a worker of this run that died on it (its
        in-flight marker survives) used one attempt, so a sample that keeps crashing Blender ends as
        failed. Markers of earlier runs were dropped when this run started (no crash: the job died)."""
        for marker in staging.inflight():
            if marker["key"] == key:  # a lost worker: of this run (e.g. Ray) a crash, of an earlier run none
                staging.charge_crash(
                    marker,
                    f"renderer process {marker['pid']} died while rendering (killed, "
                    f"crashed or aborted; attempt {marker['attempt'] + 1})",
                    self.run_id,
                )
        errors = [c["error"] for c in staging.crashes(key)]
        last = "(no Python traceback: the renderer process died)"
        for attempt in range(len(errors), self.recipe.retries + 1):
            self._exit_if_orphaned()
            staging.begin(key, attempt, self.run_id)
            in_the_run = isinstance(self.run_id, dict) and self.run_id.get("pid") == os.getpid()
            try:
                with staging.fault_log(key) if in_the_run else contextlib.nullcontext():
                    _, members = self.render_sample(scene_index, view_index)
            except Exception as err:
                staging.end(key)
                if isinstance(err, OSError) and err.errno in DISK_ERRNOS:
                    raise  # the storage is at fault, not the sample: stop, keep everything, resume later
                errors.append(f"{type(err).__name__}: {err}")
                self._build = None
                last = traceback.format_exc()
                continue
            except BaseException:  # Ctrl-C / SystemExit: not an attempt
                staging.end(key)
                raise
            self._exit_if_orphaned()
            staging.put(key, members)
            staging.end(key)
            _emit(progress, {"event": "sample", "key": key})
            return
        self._exit_if_orphaned()
        staging.fail(
            key,
            {
                "key": key,
                "index": index,
                "seed": self.recipe.seed,
                "attempts": len(errors),
                "errors": errors,
                "traceback": last,
            },
        )
        _emit(progress, {"event": "sample", "key": key, "failed": True, "error": errors[-1]})

    def _exit_if_orphaned(self) -> None:
        """A pool worker whose run died stops before it writes anything: the next run owns the folder.
        (PR_SET_PDEATHSIG already kills it on Linux; this covers the moment before it was set, and
        other systems.) os._exit: nothing of this process is worth cleaning up."""
        if self.alive is not None and not self.alive():
            os._exit(ORPHAN_EXIT)

    def close(self) -> None:
        self.renderer.close()
        if self.polarizer is not None:
            self.polarizer.close()


def _emit(progress: Progress | None, event: dict) -> None:
    if progress is not None:
        progress(event)


ORPHAN_EXIT = 75  # a pool worker that found its parent gone
