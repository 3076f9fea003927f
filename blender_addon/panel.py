"""View3D > Sidebar > Opacify."""

import bpy

from . import operators


class OPACIFY_PT_main(bpy.types.Panel):
    bl_label = "Opacify"
    bl_idname = "OPACIFY_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Opacify"

    def draw(self, context):
        layout, s = self.layout, context.scene.opacify
        problem = operators.generator_problem()
        if problem:
            layout.label(text="generator package not importable", icon="ERROR")
            layout.label(text=problem[:60])
            return
        layout.prop(s, "recipe")
        layout.prop(s, "output")
        row = layout.row(align=True)
        row.prop(s, "samples")
        row.prop(s, "seed")
        row = layout.row(align=True)
        row.prop(s, "override_resolution")
        sub = row.row(align=True)
        sub.enabled = s.override_resolution
        sub.prop(s, "width", text="")
        sub.prop(s, "height", text="")
        row = layout.row(align=True)
        row.prop(s, "override_render_samples")
        sub = row.row()
        sub.enabled = s.override_render_samples
        sub.prop(s, "render_samples", text="")
        layout.prop(s, "overwrite")
        row = layout.row(align=True)
        row.prop(s, "preview_index", text="Sample")
        row.operator("opacify.preview_sample", icon="HIDE_OFF")
        if operators.job_running(context.scene):
            layout.prop(s, "progress", text=s.status or "rendering")
            layout.operator("opacify.cancel_render", icon="CANCEL")
        else:
            layout.operator("opacify.render_dataset", icon="RENDER_ANIMATION")
            if s.status:
                layout.label(text=s.status)
        box = layout.box()
        box.label(text="Your own scene")
        box.prop(s, "metal_color")
        box.prop(s, "metal_roughness")
        box.operator("opacify.opacify_scene", icon="MATERIAL")
