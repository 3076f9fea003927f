"""Operators: preview a sample, render a dataset in the background, opacify the user's scene.

Each is a thin call into `generator`; errors are reported with self.report, not tracebacks.
"""

import tempfile
from pathlib import Path

import bpy

from . import jobs

PREVIEW_SCENE = "Opacify Preview"
_JOBS: dict = {}  # scene name -> running DatasetJob (UI state of this Blender session)


def generator_problem() -> str | None:
    """Why `generator` cannot be imported here (None when it can)."""
    try:
        import generator.scene.sampling  # noqa: F401
    except ImportError as err:
        return str(err)
    return None


def job_running(scene) -> bool:
    job = _JOBS.get(scene.name)
    return job is not None and not job.finished


def cancel_all_jobs() -> None:
    for job in _JOBS.values():
        job.cancel()
    _JOBS.clear()


def _recipe(settings):
    from generator.recipe import load_recipe

    recipe = load_recipe(bpy.path.abspath(settings.recipe))
    render = {}
    if settings.override_resolution:
        render.update(width=settings.width, height=settings.height)
    if settings.override_render_samples:
        render["samples"] = settings.render_samples
    return recipe.with_overrides(render=render, seed=settings.seed, samples=settings.samples)


class _GeneratorOperator:
    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "opacify") and generator_problem() is None


class OPACIFY_OT_preview_sample(_GeneratorOperator, bpy.types.Operator):
    """Build one sampled scene of the recipe in a new scene, to look at it"""

    bl_idname = "opacify.preview_sample"
    bl_label = "Preview sample"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from generator.recipe import RecipeError
        from generator.render.cycles.session import CyclesRenderer
        from generator.scene.assets import DatasetStore
        from generator.scene.sampling import describe, sample_scene

        settings = context.scene.opacify
        try:
            recipe = _recipe(settings)
        except RecipeError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        index = settings.preview_index
        # meshes of the preview go next to the dataset (or a temp folder), never into the add-on folder
        root = (
            Path(bpy.path.abspath(settings.output)) / ".preview"
            if settings.output
            else Path(tempfile.mkdtemp(prefix="opacify-preview-"))
        )
        build = sample_scene(recipe, index // recipe.views_per_scene, DatasetStore(root))
        desc = describe(recipe, build, index % recipe.views_per_scene)
        old = bpy.data.scenes.get(PREVIEW_SCENE)
        if old is not None:
            for obj in list(old.objects):
                bpy.data.objects.remove(obj, do_unlink=True)
            bpy.data.scenes.remove(old)
        scene = bpy.data.scenes.new(PREVIEW_SCENE)
        renderer = CyclesRenderer(root, scene=scene)
        renderer.build(desc)
        renderer.release()
        if context.window is not None:
            context.window.scene = scene
        self.report({"INFO"}, f"previewing {desc.key} in scene '{PREVIEW_SCENE}' ({len(desc.objects)} objects)")
        return {"FINISHED"}


class OPACIFY_OT_render_dataset(_GeneratorOperator, bpy.types.Operator):
    """Render the recipe's samples into the output folder in a background process (Esc cancels)"""

    bl_idname = "opacify.render_dataset"
    bl_label = "Render dataset"

    _timer = None

    def start(self, context) -> "jobs.DatasetJob":
        s = context.scene.opacify
        if not s.recipe or not s.output:
            raise ValueError("choose a recipe file and an output folder first")
        _recipe(s)  # validate before anything starts
        argv = jobs.command(
            bpy.path.abspath(s.recipe),
            bpy.path.abspath(s.output),
            samples=s.samples,
            seed=s.seed,
            resolution=(s.width, s.height) if s.override_resolution else None,
            render_samples=s.render_samples if s.override_render_samples else None,
            overwrite=s.overwrite,
        )
        job = jobs.DatasetJob(argv)
        _JOBS[context.scene.name] = job
        s.status, s.progress = "starting", 0.0
        return job

    def invoke(self, context, event):
        from generator.recipe import RecipeError

        try:
            self.job = self.start(context)
        except (RecipeError, ValueError) as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.5, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        s, wm = context.scene.opacify, context.window_manager
        if event.type == "ESC" or _JOBS.get(context.scene.name) is not self.job:
            self.job.cancel()
            return self._finish(context, "cancelled (re-run to resume)")
        if event.type == "TIMER":
            s.progress = self.job.poll()
            s.status = f"{self.job.done}/{self.job.planned} samples"
            wm.progress_update(int(s.progress * 1000))
            for area in context.screen.areas if context.screen else []:
                area.tag_redraw()
            if self.job.finished:
                ok = self.job.process.returncode == 0
                return self._finish(context, "done" if ok else f"failed: {self.job.error()}")
        return {"PASS_THROUGH"}

    def _finish(self, context, status):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.scene.opacify.status = status
        _JOBS.pop(context.scene.name, None)
        self.report({"INFO"} if status == "done" else {"WARNING"}, f"Opacify: {status}")
        return {"FINISHED"} if status == "done" else {"CANCELLED"}


class OPACIFY_OT_cancel_render(bpy.types.Operator):
    """Stop the running dataset render (finished samples are kept)"""

    bl_idname = "opacify.cancel_render"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return job_running(context.scene)

    def execute(self, context):
        job = _JOBS.pop(context.scene.name, None)
        if job is not None:
            job.cancel()
        return {"FINISHED"}


class OPACIFY_OT_opacify_scene(_GeneratorOperator, bpy.types.Operator):
    """Render this scene's transparent objects and their metallic twin, with masks, depth and normals,
    from the active camera into the output dataset (your materials are restored afterwards)"""

    bl_idname = "opacify.opacify_scene"
    bl_label = "Opacify this scene"

    def execute(self, context):
        from generator.opacify_scene import opacify_scene

        s = context.scene.opacify
        if not s.output:
            self.report({"ERROR"}, "choose an output folder first")
            return {"CANCELLED"}
        try:
            key = opacify_scene(
                context.scene,
                bpy.path.abspath(s.output),
                metal_color=tuple(s.metal_color),
                metal_roughness=s.metal_roughness,
                samples=s.render_samples if s.override_render_samples else 64,
                seed=s.seed,
            )
        except (ValueError, RuntimeError) as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        s.status = f"wrote sample {key}"
        self.report({"INFO"}, f"Opacify: wrote sample {key} to {s.output}")
        return {"FINISHED"}
