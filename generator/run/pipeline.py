"""Run a recipe into a dataset folder: plan -> workers (one long-lived renderer each) -> shards.

The renderer is chosen by name and imported inside the worker, so this module stays bpy-free.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from generator.dataset import store as dataset
from generator.labels import masks as labels
from generator.dataset import lock
from generator.dataset import target as storage
from generator.dataset.store import DatasetStore, ShardPlan, Staging
from generator.codecs import exr_bytes
from generator.recipe import Recipe, RecipeError
from generator.scene.sampling import SceneBuild, describe, sample_scene

Progress = Callable[[dict], None]


class DatasetExistsError(RuntimeError):
    pass


class StopRequested(KeyboardInterrupt):
    """Stop after the current sample (the CLI's first Ctrl-C); a plain KeyboardInterrupt stops at once."""


@dataclass
class RunSummary:
    out: Path | str  # the folder, or the fsspec URL
    planned: int
    rendered: int = 0
    resumed: int = 0
    failed: int = 0
    shards: int = 0
    seconds: float = 0.0
    failures: list = field(default_factory=list)


def make_renderer(name: str, root: Path, threads: int, device: str):
    if name == "cycles":
        from generator.render.cycles.session import CyclesRenderer

        return CyclesRenderer(root, threads=threads, device=device)
    raise ValueError(f"unknown renderer {name!r}; allowed: cycles")


CYCLES_MEMBERS = {"transparent.png", "opaque.png", "mask_obj.png", "mask_tr.png", "depth.exr", "normal.exr",
                  "transparent.exr", "opaque.exr", "plane_distance.exr"}


def make_polarizer(recipe: Recipe, root: Path):
    """The Mitsuba adapter for `stokes` (imported only when asked for)."""
    from generator.render.mitsuba.stokes import MitsubaRenderer

    p = recipe.polarization
    return MitsubaRenderer(root, spectral=p.spectral, spp=p.samples, max_depth=p.max_depth,
                           device=recipe.render.device, preference=p.variant)


def check_polarization(recipe: Recipe) -> str | None:
    """Fail before any render when `stokes` is asked for and no polarized variant loads."""
    if "stokes" not in recipe.outputs:
        return None
    from generator.render.mitsuba.stokes import choose_variant

    return choose_variant(recipe.polarization.spectral, recipe.render.device, recipe.polarization.variant)


def check_inpainter(recipe: Recipe) -> None:
    """Fail before any render when `augmented` is asked for with a hook that is not a usable
    function(image, mask) (`opacify validate` runs the same check)."""
    if "augmented" in recipe.outputs:
        from generator.labels.inpaint import load_inpainter

        try:
            load_inpainter(recipe.augment.inpainter, recipe.augment.radius_px)
        except ValueError as err:
            reason = str(err).removeprefix(f"augment.inpainter {recipe.augment.inpainter!r}: ")
            raise RecipeError("<recipe>", [("augment.inpainter", recipe.augment.inpainter, reason)]) from None


def encode_sample(recipe: Recipe, desc, raw, timings: dict, renderer_info: dict, polar=None) -> dict[str, bytes]:
    """The WebDataset members of one sample (adds encode_s to `timings` before meta.json is written)."""
    t0 = time.perf_counter()
    lab = labels.make_labels(raw, desc.camera.cam_to_world)
    visible = labels.visible_pixels(lab["mask_obj"], [o.id for o in desc.objects])
    images = {
        "transparent.png": lambda: dataset.encode_png(labels.srgb8(raw.transparent)),
        "opaque.png": lambda: dataset.encode_png(labels.srgb8(raw.opaque)),
        "mask_obj.png": lambda: dataset.encode_png(lab["mask_obj"]),
        "mask_tr.png": lambda: dataset.encode_png(lab["mask_tr"]),
        "depth.exr": lambda: exr_bytes({"Z": lab["depth"]}),
        "normal.exr": lambda: exr_bytes({c: lab["normal"][..., i] for i, c in enumerate("XYZ")}),
        "transparent.exr": lambda: exr_bytes({"RGB": raw.transparent}),
        "opaque.exr": lambda: exr_bytes({"RGB": raw.opaque}),
        "plane_distance.exr": lambda: plane_distance_member(desc, lab["depth"], lab["normal"]),
    }
    wanted = [m for m in dataset.member_names(recipe) if m in CYCLES_MEMBERS]
    members = {name: images[name]() for name in wanted}
    meta = sample_meta(desc, visible, timings, renderer_info)
    from generator.labels.per_object import pose_lens_extras  # markers, distortion, per-object passes (opt-in sections)

    pose_lens_extras(recipe, desc, raw, members, meta)
    if "augmented" in recipe.outputs:
        members["augmented.png"], meta["augmented"] = augmented_member(recipe, desc, raw, lab)
    if "depth_raw" in recipe.outputs:
        members["depth_raw.png"], meta["depth_raw"] = raw_depth_member(recipe, desc, raw, lab)
    if polar is not None:
        polar_members, meta["polarization"] = stokes_members(recipe, polar)
        members.update(polar_members)
    timings["encode_s"] = time.perf_counter() - t0
    members["meta.json"] = json.dumps(meta, indent=1, allow_nan=False).encode()  # strict JSON: no NaN/Infinity
    return members


def augmented_member(recipe: Recipe, desc, raw, lab) -> tuple[bytes, dict]:
    """The transparent image with the marker plate inpainted away (seed 004 section 2.4)."""
    from generator.labels import inpaint

    a = recipe.augment
    remove, keep = inpaint.plate_and_objects(desc.objects)
    image = inpaint.augment(labels.srgb8(raw.transparent), lab["mask_obj"], remove, keep,
                            inpaint.load_inpainter(a.inpainter, a.radius_px), a.grow_px, a.feather_px)
    return dataset.encode_png(image), {"inpainter": a.inpainter, "removed_ids": remove, "kept_ids": keep}


def raw_depth_member(recipe: Recipe, desc, raw, lab) -> tuple[bytes, dict]:
    """Simulated raw sensor depth (uint16 mm, 0 = invalid) and its meta.json entry."""
    from generator.labels import sensor_depth as sd

    settings = recipe.sensor_depth
    if settings.model == "stereo":
        if raw.ir_pair is None:
            raise RuntimeError("sensor_depth.model 'stereo' needs the IR pair render")
        result = sd.stereo_raw_depth(*raw.ir_pair, desc.camera.K, settings)
        return dataset.encode_png(result), sd.sensor_meta(settings)
    result = sd.simulate(lab["depth"], raw.depth_behind, lab["mask_obj"], lab["mask_tr"], desc.objects,
                         desc.camera.K, sd.sensor_rng(recipe.seed, desc.index), settings)
    return dataset.encode_png(result.raw_mm), sd.sensor_meta(settings, result, lab["mask_tr"])


def plane_distance_member(desc, depth, normal) -> bytes:
    """Seed 002 Eq. (7): D(p) = depth(p) * (N(p) . K^-1 p~), so depth = D / (N . K^-1 p~)."""
    from generator.labels.polarization import plane_distance

    return exr_bytes({"D": plane_distance(depth, normal, desc.camera.K)})


def stokes_members(recipe: Recipe, polar) -> tuple[dict[str, bytes], dict]:
    """stokes/polarizers/dolp/aolp EXRs of a Mitsuba render, and its meta.json entry."""
    from generator.labels import polarization as pol

    s = [polar.stokes[:, :, i] for i in range(4)]  # (H, W) mono or (H, W, 3) colour
    suffix = [""] if s[0].ndim == 2 else [".R", ".G", ".B"]

    def channels(prefix_arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for name, a in prefix_arrays.items():
            for i, sfx in enumerate(suffix):
                out[name + sfx] = a if a.ndim == 2 else a[..., i]
        return out

    polarizers = pol.polarizer_images(*s[:3])
    members = {
        "stokes.exr": exr_bytes(channels({f"S{i}": s[i] for i in range(4)})),
        "polarizers.exr": exr_bytes(channels(polarizers)),
        "dolp.exr": exr_bytes(channels({"DoLP": pol.dolp(*s[:3])})),
        "aolp.exr": exr_bytes(channels({"AoLP": pol.aolp(s[1], s[2])})),
    }
    if recipe.polarization.mosaic:
        members["pol_raw.exr"] = exr_bytes(channels({"raw": pol.mosaic(polarizers)}))
    meta = {
        "renderer": "mitsuba", "variant": polar.variant, "spectral": recipe.polarization.spectral,
        "samples": recipe.polarization.samples, "max_depth": recipe.polarization.max_depth,
        "aolp_convention": pol.AOLP_CONVENTION, "fallbacks": polar.fallbacks, "seconds": polar.seconds,
    }
    return members, meta


def sample_meta(desc, visible: dict[int, int], timings: dict, renderer_info: dict) -> dict:
    c = desc.camera
    objects = []
    for o in desc.objects:
        entry = o.model_dump(mode="json", include={"id", "name", "category", "transparent", "mesh",
                                                   "object_to_world", "parts", "materials"})
        entry["material"] = entry["materials"][0]
        entry["visible_pixels"] = visible[o.id]
        entry["fully_occluded"] = visible[o.id] == 0
        objects.append(entry)
    return {
        "key": desc.key, "index": desc.index, "scene_index": desc.scene_index, "view_index": desc.view_index,
        "seed": desc.seed, "render_seed": desc.render.seed,
        "width": c.width, "height": c.height, "K": c.K, "cam_to_world": c.cam_to_world,
        "camera_convention": "OpenCV (x right, y down, z forward); world Z up; metres",
        "objects": objects, "environment": desc.environment.model_dump(mode="json"),
        "render": {**desc.render.model_dump(mode="json"), **renderer_info},
        "versions": dataset.software_versions(), "timings": timings,
        "scene": desc.model_dump(mode="json"),
    }


class Worker:
    """Renders shards in one long-lived process: the renderer is created once (and again every
    `recycle_after` renders, when set). With `publish` (an fsspec URL) each finished shard goes there."""

    def __init__(self, recipe: Recipe, root: Path, renderer: str = "cycles", threads: int = 0, *,
                 publish: str | None = None, recycle_after: int = 0, run_id: dict | None = None,
                 alive: Callable[[], bool] | None = None):
        self.recipe, self.root = recipe, Path(root)
        self.run_id = run_id  # the run this worker renders for, in its in-flight markers (Staging.begin)
        self.alive = alive  # a pool worker's check that its parent still lives (see _die_with_parent)
        self.store = DatasetStore(self.root)
        self.renderer_name, self.threads = renderer, threads or recipe.render.threads
        self.recycle_after, self._renders = recycle_after, 0
        self.target = storage.Target(publish) if publish else None
        self.wants_behind = "depth_raw" in recipe.outputs and recipe.sensor_depth.model == "rule"
        self._build: SceneBuild | None = None
        self._start_renderers()

    def _start_renderers(self) -> None:
        self.renderer = make_renderer(self.renderer_name, self.root, self.threads, self.recipe.render.device)
        self.renderer_info = {"renderer": self.renderer_name,
                              "device_used": getattr(self.renderer, "device_used", "cpu")}
        self.polarizer = make_polarizer(self.recipe, self.root) if "stokes" in self.recipe.outputs else None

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
        raw = self.renderer.render(desc, behind=self.wants_behind, opaque="opaque" in self.recipe.outputs)
        if "depth_raw" in self.recipe.outputs and self.recipe.sensor_depth.model == "stereo":
            from generator.render.cycles.stereo_ir import render_ir_pair

            t_ir = time.perf_counter()
            raw.ir_pair = render_ir_pair(self.renderer, desc, self.recipe.sensor_depth)
            raw.timings["render_ir_pair_s"] = time.perf_counter() - t_ir
        t2 = time.perf_counter()
        polar = self.polarizer.render(desc) if self.polarizer is not None else None
        t3 = time.perf_counter()
        timings = {"sample_s": t1 - t0, **raw.timings, "render_s": t2 - t1, "mitsuba_s": t3 - t2}
        members = encode_sample(self.recipe, desc, raw, timings, self.renderer_info, polar)
        return desc.key, members

    def run_shard(self, shard: ShardPlan, progress: Progress | None = None) -> dict:
        staging = Staging(self.root, shard)
        if self.target is not None:
            self.target.fetch_shard(self.root, shard)
        dataset.restage_existing(self.root, shard, staging)
        keys = dataset.plan_keys(shard)
        for index, key in zip(shard.indices, keys):
            scene_index, view_index = divmod(index, self.recipe.views_per_scene)
            if staging.done(key):
                _emit(progress, {"event": "sample", "key": key, "resumed": True})
                continue
            self._render_with_retries(staging, index, scene_index, view_index, key, progress)
        samples = staging.samples(keys)
        self._exit_if_orphaned()
        record = dataset.write_shard(self.root, shard, samples, staging.failures(keys))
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
            if marker["key"] != key:
                continue
            if lock.same_process(marker.get("run"), self.run_id):  # a lost worker of this run (e.g. Ray)
                staging.add_crash(key, f"renderer process {marker['pid']} died while rendering "
                                       f"(killed, crashed or aborted; attempt {marker['attempt'] + 1})")
            else:
                staging.end(key)
        errors = [c["error"] for c in staging.crashes(key)]
        last = "(no Python traceback: the renderer process died)"
        for attempt in range(len(errors), self.recipe.retries + 1):
            self._exit_if_orphaned()
            staging.begin(key, attempt, self.run_id)
            try:
                _fault_hook(key)
                _, members = self.render_sample(scene_index, view_index)
            except Exception as err:  # noqa: BLE001 - recorded per sample, the run goes on
                staging.end(key)
                if isinstance(err, OSError) and err.errno in dataset.DISK_ERRNOS:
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
        staging.fail(key, {"key": key, "index": index, "seed": self.recipe.seed, "attempts": len(errors),
                           "errors": errors, "traceback": last})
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


FAULT_ABORT_ENV = "OPACIFY_FAULT_ABORT_KEYS"
ORPHAN_EXIT = 75  # a pool worker that found its parent gone


def _fault_hook(key: str) -> None:
    """Test hook: OPACIFY_FAULT_ABORT_KEYS="s0000002_v000,..." makes the worker call os.abort() right
    before rendering those samples - the way a Blender crash (segfault, abort) looks to the pipeline."""
    keys = os.environ.get(FAULT_ABORT_ENV)
    if keys and key in keys.split(","):
        os.abort()


def prepare_output(recipe: Recipe, root: Path, overwrite: bool) -> Recipe:
    """Refuse to mix a different recipe into an existing dataset; resume the same one. Returns the
    recipe to resume with: `recipe`, plus the outputs `opacify add` gave the dataset since."""
    root = Path(root)
    state = root / dataset.STATE / "recipe.json"
    if overwrite and root.exists():
        for name in dataset.DATASET_ENTRIES:
            _remove_entry(root / name)
    stored = json.loads(state.read_text()) if state.exists() else None
    recipe = with_added_outputs(recipe, stored)
    _refuse_other_recipe(root, stored, (root / "manifest.json").exists(), recipe)
    root.mkdir(parents=True, exist_ok=True)
    dataset.write_recipe_state(root, recipe)
    return recipe


def _remove_entry(path: Path) -> None:
    """--overwrite removes `path`; of DIR/.opacify it keeps the lock files this run holds (generator.dataset.lock)."""
    import shutil

    if path.name == dataset.STATE and path.is_dir():
        for child in path.iterdir():
            if not child.name.startswith(lock.LOCK):
                _remove_entry(child)
    elif path.is_dir():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def prepare_target(target: storage.Target, recipe: Recipe, root: Path, overwrite: bool) -> Recipe:
    """prepare_output for an fsspec target (its .opacify/recipe.json) and its local staging folder."""
    if overwrite:
        target.clear()
    state = target.read_json(f"{dataset.STATE}/recipe.json")
    recipe = with_added_outputs(recipe, state)
    _refuse_other_recipe(target.url, state, target.exists("manifest.json"), recipe)
    recipe = prepare_output(recipe, root, overwrite)
    local = Path(root) / dataset.STATE / "recipe.json"
    if state != json.loads(local.read_text()):  # new, or the sample count changed
        target.put(local, f"{dataset.STATE}/recipe.json")
    return recipe


def stored_recipe_state(root: Path, target: storage.Target | None) -> dict | None:
    """DIR/.opacify/recipe.json of the dataset a run resumes (None: a new dataset)."""
    if target is not None:
        return target.read_json(f"{dataset.STATE}/recipe.json")
    path = Path(root) / dataset.STATE / "recipe.json"
    return json.loads(path.read_text()) if path.exists() else None


def with_added_outputs(recipe: Recipe, state: dict | None) -> Recipe:
    """`recipe` with the outputs `opacify add` added to the stored dataset, when those are all it
    lacks (the samples a resume renders then get them too); else `recipe` as it is."""
    from generator.run.add import ADDABLE
    from generator.recipe import OUTPUTS

    if state is None:
        return recipe
    added = [o for o in state["recipe"].get("outputs", []) if o not in recipe.outputs]
    if not added or not set(added) <= set(ADDABLE):
        return recipe
    extended = recipe.model_copy(update={"outputs": [o for o in OUTPUTS if o in recipe.outputs or o in added]})
    return extended if dataset.recipe_fingerprint(extended) == state["fingerprint"] else recipe


def _refuse_other_recipe(where, state: dict | None, has_manifest: bool, recipe: Recipe) -> None:
    if state is not None:
        if state["fingerprint"] != dataset.recipe_fingerprint(recipe):
            raise DatasetExistsError(f"{where} holds a dataset made from a different recipe "
                                     f"({_recipe_differences(state['recipe'], recipe)}); {_advice(where, state, recipe)}")
    elif has_manifest:
        raise DatasetExistsError(f"{where} holds a dataset without resume state (.opacify/recipe.json); choose "
                                 "another --out, or pass --overwrite to delete it and start over")


def _advice(where, state: dict, recipe: Recipe) -> str:
    """What to do instead: `opacify add` when the new recipe only asks for outputs it can add."""
    from generator.run.add import ADDABLE

    stored_outputs = state["recipe"].get("outputs", [])
    new = [o for o in recipe.outputs if o not in stored_outputs]
    without_new = recipe.model_copy(update={"outputs": [o for o in recipe.outputs if o not in new]})
    if new and set(new) <= set(ADDABLE) and dataset.recipe_fingerprint(without_new) == state["fingerprint"]:
        return (f"to give its samples {', '.join(new)}, run `opacify add {where} --outputs {' '.join(new)}` "
                "(then this run resumes it), or choose another --out")
    return ("resume it with the recipe it was made with, choose another --out, or pass --overwrite to delete it "
            "and start over")


def _recipe_differences(stored: dict, recipe: Recipe, limit: int = 4) -> str:
    """The first recipe fields that differ, as `path: stored -> new`."""
    def flat(value, prefix=""):
        if isinstance(value, dict):
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}.").items()}
        return {prefix.rstrip("."): value}

    old, new = flat({**stored, "samples": None}), flat({**recipe.model_dump(mode="json"), "samples": None})
    diffs = [f"{k}: {old.get(k, '(unset)')!r} -> {new.get(k, '(unset)')!r}"
             for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    more = f", and {len(diffs) - limit} more" if len(diffs) > limit else ""
    return "differs in " + ", ".join(diffs[:limit]) + more if diffs else "other settings"


def _output(out, staging, workers: int, backend: str) -> tuple[Path, storage.Target | None]:
    """The local folder a run writes into, and the fsspec target it publishes to (None: `out` is local)."""
    if not storage.is_url(out):
        if staging is not None:
            raise ValueError("staging is only for an fsspec URL out; a local out folder is its own staging")
        return Path(out), None
    target = storage.Target(out)
    if target.in_process and (workers > 1 or backend == "ray"):
        raise ValueError(f"{out}: a memory:// filesystem exists only in this process; use workers=1")
    return (Path(staging) if staging is not None else storage.default_staging(out)), target


# -- process pool ---------------------------------------------------------------------------
_WORKER: Worker | None = None
_QUEUE = None
_STOP = None
_PARENT_PID: int | None = None
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _init_worker(recipe_json: str, root: str, renderer: str, threads: int, queue, stop, publish: str | None,
                 recycle_after: int, run_id: dict | None = None, parent_pid: int | None = None) -> None:
    global _WORKER, _QUEUE, _STOP
    import signal
    import sys

    _die_with_parent(parent_pid)
    # Ctrl-C in a terminal signals the whole process group: only the parent handles it (stop after
    # the current sample, cli._StopOnSigint) and tells the workers through `stop`.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A parent that already imported bpy has bpy's scripts/modules on sys.path (spawn copies it):
    # there `import bpy` would find the pure-Python bpy package instead of the bpy module.
    sys.path[:] = [p for p in sys.path if not ("/bpy/" in p.replace(os.sep, "/") and "/scripts" in p)]
    _QUEUE, _STOP = queue, stop
    _WORKER = Worker(Recipe.model_validate_json(recipe_json), Path(root), renderer, threads, publish=publish,
                     recycle_after=recycle_after, run_id=run_id,
                     alive=None if parent_pid is None else _parent_alive)
    queue.put({"event": "worker", "pid": os.getpid()})


def _die_with_parent(parent_pid: int | None) -> None:
    """A pool process (worker or the queue's manager) dies with the run: `kill -9` of `opacify run`
    must not leave renderers running that publish shards into a folder the next run owns. Linux:
    the kernel sends SIGKILL when the parent dies (prctl PR_SET_PDEATHSIG); everywhere, Worker checks
    the parent before each write (_exit_if_orphaned). Exits now if the parent is gone already."""
    global _PARENT_PID
    if parent_pid is None:
        return
    _PARENT_PID = parent_pid
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the checks before each write remain
        pass
    if not _parent_alive():
        os._exit(ORPHAN_EXIT)


def _parent_alive() -> bool:
    return os.getppid() == _PARENT_PID


def _run_shard_in_worker(shard: ShardPlan) -> dict:
    _check_stop()
    return _WORKER.run_shard(shard, _report)


def _report(event: dict) -> None:
    _QUEUE.put(event)
    _check_stop()


def _check_stop() -> None:
    if _STOP.is_set():  # the parent was interrupted: stop between samples, as a single process does
        raise KeyboardInterrupt


def run(
    recipe: Recipe,
    out: Path,
    *,
    workers: int = 1,
    shard: int | None = None,
    num_shards: int | None = None,
    overwrite: bool = False,
    renderer: str = "cycles",
    progress: Progress | None = None,
    backend: str = "process",
    ray_options: dict | None = None,
    staging: Path | None = None,
    recycle_after: int = 0,
    keep_failed: bool = False,
) -> RunSummary:
    """Render every planned sample not yet in `out`; returns what happened.

    backend "process" (default): `workers` processes on this machine (1 = in this process);
    "ray": long-lived Ray actors (generator.run.ray_backend.run_ray; `ray_options` = address,
    num_cpus_per_worker, num_gpus_per_worker). Both run the same deterministic shard plan.
    `out` is a folder or an fsspec URL (str, e.g. "s3://bucket/prefix"): then samples are staged in
    `staging` (default storage.default_staging(out)) and finished shards published to the URL
    (generator.dataset.target). `recycle_after` N > 0: every worker re-creates its renderer after N renders.
    Samples that failed in earlier runs are rendered again unless `keep_failed`.

    The run holds the folder's lock (generator.dataset.lock.DatasetLock; DatasetLocked if another writer
    has it) and keeps manifest.json true while it writes: at the start, after each shard, at the end."""
    if backend not in ("process", "ray"):
        raise ValueError(f"unknown backend {backend!r}; allowed: process, ray")
    root, target = _output(out, staging, workers, backend)
    t0 = time.perf_counter()
    if not overwrite:  # (read again under the lock) the recipe `opacify add` extended, for the checks
        recipe = with_added_outputs(recipe, stored_recipe_state(root, target))
    check_polarization(recipe)
    check_inpainter(recipe)
    with lock.DatasetLock(root, "opacify run", shard, num_shards) as held:
        if target is None:
            recipe = prepare_output(recipe, root, overwrite)
        else:
            recipe = prepare_target(target, recipe, root, overwrite)
        summary = RunSummary(out=out if target else root, planned=0)
        _run_locked(recipe, root, target, summary, held.me, keep_failed, progress,
                    dict(workers=workers, shard=shard, num_shards=num_shards, renderer=renderer, backend=backend,
                         ray_options=ray_options, recycle_after=recycle_after))
    summary.seconds = time.perf_counter() - t0
    return summary


def _run_locked(recipe, root, target, summary: RunSummary, run_id: dict, keep_failed: bool, progress,
                how: dict) -> None:
    plans = dataset.shard_plans(recipe)
    mine = dataset.select_shards(plans, how["shard"], how["num_shards"])
    for p in mine:  # no earlier run lives (we hold the lock): its markers are no crashes
        Staging(root, p).forget_earlier_runs(keep_failed)
    manifest = _LiveManifest(root, target, recipe, plans, run_id)
    todo = [p for p in mine if _needs_work(manifest.records[p.name], keep_failed)]
    for p in todo:  # not listed while it is (re)written: readers use only what the manifest lists
        manifest.records[p.name] = None
    manifest.publish(writing=True)
    summary.planned = sum(len(p.indices) for p in mine)
    _emit(progress, {"event": "start", "planned": summary.planned,
                     "done": summary.planned - sum(len(p.indices) for p in todo)})

    seen: set[str] = set()

    def on_event(event: dict) -> None:
        if event["event"] == "sample":
            if event["key"] in seen:  # a shard resubmitted after a lost worker re-reports its staged samples
                return
            seen.add(event["key"])
            summary.resumed += bool(event.get("resumed"))
            summary.failed += bool(event.get("failed"))
            summary.rendered += not event.get("resumed") and not event.get("failed")
        elif event["event"] == "shard":
            manifest.shard_done(event["name"])
        _emit(progress, event)

    options = {"publish": target.url if target else None, "recycle_after": how["recycle_after"], "run_id": run_id}
    try:
        _render(recipe, root, how, todo, on_event, options)
    except BaseException:  # storage error, Ctrl-C: the manifest lists what is finished, not "writing"
        manifest.publish_if_possible()
        raise
    final = manifest.publish(writing=False, reread=True)
    summary.shards = len(final["shards"])
    summary.failures = final["failures"]


def _render(recipe, root, how: dict, todo, on_event, options: dict) -> None:
    if not todo:
        return
    if how["backend"] == "ray":
        from generator.run.ray_backend import run_ray

        run_ray(recipe, root, how["renderer"], how["workers"], todo, on_event, **options, **(how["ray_options"] or {}))
    elif how["workers"] <= 1:
        worker = Worker(recipe, root, how["renderer"], **options)
        try:
            for p in todo:
                worker.run_shard(p, on_event)
        finally:
            worker.close()
    else:
        _run_pool(recipe, root, how["renderer"], how["workers"], todo, on_event, options)


def _needs_work(record: dict | None, keep_failed: bool) -> bool:
    """A shard is rendered when it is not finished, or (unless --keep-failed) has failed samples:
    those are rendered again, its other samples re-staged from its tar."""
    return record is None or (bool(record["failures"]) and not keep_failed)


class _LiveManifest:
    """manifest.json kept true during a run: written (atomically) at the start, after every finished
    shard and at the end. While the run goes on it says `"writing": true` and names the writer."""

    def __init__(self, root: Path, target: storage.Target | None, recipe: Recipe, plans, run_id: dict):
        self.root, self.target, self.recipe, self.plans, self.run_id = root, target, recipe, plans, run_id
        self.records = self._read(plans)

    def _read(self, plans) -> dict[str, dict | None]:
        found = self.target.records(plans) if self.target else [dataset.shard_record(self.root, p) for p in plans]
        return {p.name: r for p, r in zip(plans, found)}

    def shard_done(self, tar_name: str) -> None:
        plan = next((p for p in self.plans if f"{p.name}.tar" == tar_name), None)
        if plan is not None:
            self.records.update(self._read([plan]))
            self.publish(writing=True)

    def publish(self, writing: bool, reread: bool = False) -> dict:
        if reread:  # the final manifest: every shard's record as it is now (other SLURM jobs' too)
            self.records = self._read(self.plans)
        extra = {"writing": True, "writer": self.run_id} if writing else None
        manifest = dataset.write_manifest(self.root, self.recipe, self.plans, extra,
                                          records=[self.records[p.name] for p in self.plans])
        if self.target is not None:
            self.target.put(self.root / "manifest.json", "manifest.json")
        return manifest

    def publish_if_possible(self) -> None:
        """The manifest of a run that stops on an error: best effort (the disk may be what failed)."""
        try:
            self.publish(writing=False)
        except OSError:
            pass


MAX_IDLE_RESTARTS = 3  # pool restarts in a row that render nothing before the run gives up


def _run_pool(recipe, out, renderer, workers, todo, on_event, options: dict) -> None:
    """Shards over a process pool. A worker that dies (SIGKILL, OOM, Blender abort) breaks the pool
    (BrokenProcessPool): the pool is restarted and the unfinished shards resubmitted; their staged
    samples are reused and the sample the dead process was rendering uses up one attempt."""
    from multiprocessing.managers import SyncManager

    ctx = mp.get_context("spawn")  # fork after bpy/OpenMP is unsafe; each worker imports bpy once
    manager = SyncManager(ctx=ctx)
    manager.start(_die_with_parent, (os.getpid(),))  # the queue's server process dies with the run too
    queue, stop = manager.Queue(), manager.Event()
    threads = recipe.render.threads or max(1, (os.cpu_count() or 1) // workers)
    initargs = (recipe.model_dump_json(), str(out), renderer, threads, queue, stop, options["publish"],
                options["recycle_after"], options["run_id"], os.getpid())
    remaining = {p.name: p for p in todo}
    idle = 0
    progress = {"n": 0}

    def counted(event: dict) -> None:
        progress["n"] += event["event"] in ("sample", "shard")
        on_event(event)

    try:
        while remaining:
            before = progress["n"]
            exitcodes = _pool_pass(ctx, min(workers, len(remaining)), initargs, queue, remaining, counted, stop, out)
            if exitcodes is None:
                return
            crashed = _account_crashes(out, remaining.values(), exitcodes, options["run_id"])
            on_event({"event": "workers_lost", "exitcodes": exitcodes, "crashed_samples": crashed,
                      "resubmitting": sorted(remaining)})
            idle = 0 if progress["n"] > before or crashed else idle + 1
            if idle >= MAX_IDLE_RESTARTS:
                raise RuntimeError(f"worker processes died {idle} times in a row without rendering a sample "
                                   f"(exit codes {exitcodes}); see the worker output above")
    finally:
        manager.shutdown()


def _pool_pass(ctx, workers, initargs, queue, remaining, on_event, stop, out) -> dict | None:
    """One process pool over the remaining shards; None when all finished, else the workers' exit codes."""
    from concurrent.futures.process import BrokenProcessPool

    procs, broken = {}, False
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=initargs)
    try:
        futures = {pool.submit(_run_shard_in_worker, p): p.name for p in remaining.values()}
        pending = set(futures)
        while pending and not broken:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            procs.update(getattr(pool, "_processes", None) or {})  # pid -> Process, for exit codes
            _drain(queue, on_event)
            for future in done:
                try:
                    future.result()
                except BrokenProcessPool:
                    broken = True
                else:
                    remaining.pop(futures[future])
    except StopRequested:
        _stop_workers(pool, stop, out, remaining.values())
        raise
    except KeyboardInterrupt:
        _terminate_workers(pool, out, remaining.values())
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    _drain(queue, on_event)
    if not broken:
        return None
    return {pid: proc.exitcode for pid, proc in procs.items()}


def _stop_workers(pool, stop, out, plans) -> None:
    """The workers finish the sample they are rendering, then stop; a KeyboardInterrupt meanwhile
    (the second Ctrl-C) stops them at once."""
    stop.set()
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt:
        _terminate_workers(pool, out, plans)
        raise


def _terminate_workers(pool, out, plans) -> None:
    """SIGTERM every worker now. As when the pool stops a worker itself, the samples they were
    rendering use no attempt: their in-flight markers are dropped."""
    procs = dict(getattr(pool, "_processes", None) or {})
    for proc in procs.values():
        proc.terminate()
    for proc in procs.values():
        proc.join(timeout=10)
    for plan in plans:
        staging = Staging(out, plan)
        for marker in staging.inflight():
            if marker["pid"] in procs:
                staging.end(marker["key"])


def _drain(queue, on_event) -> None:
    while not queue.empty():
        on_event(queue.get())


def _account_crashes(out, plans, exitcodes: dict, run_id: dict | None = None) -> list[str]:
    """After a pool broke (this run, the parent, lives on): the sample a dead worker was rendering
    used one attempt; samples of workers the pool itself stopped (SIGTERM) did not. Returns the keys
    charged with a crash."""
    import signal

    charged = []
    for plan in plans:
        staging = Staging(out, plan)
        for marker in staging.inflight():
            code = exitcodes.get(marker["pid"])
            if code == -signal.SIGTERM or (run_id and not lock.same_process(marker.get("run"), run_id)):
                staging.end(marker["key"])
                continue
            how = (f"signal {signal.Signals(-code).name}" if code is not None and code < 0 and -code in
                   signal.valid_signals() else f"exit code {code}")
            staging.add_crash(marker["key"], f"renderer process {marker['pid']} died with {how} while rendering "
                                             f"(attempt {marker['attempt'] + 1})")
            charged.append(marker["key"])
    return charged
