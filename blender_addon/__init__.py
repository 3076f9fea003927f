"""Opacify add-on: a thin panel over the `generator` package (View3D > Sidebar > Opacify).

The `generator` package and its dependencies must be importable by Blender's Python (see
docs/addon.md); the panel says so when they are not.
"""

import bpy

from . import operators, panel, properties

CLASSES = (
    properties.OPACIFY_PG_settings,
    operators.OPACIFY_OT_preview_sample,
    operators.OPACIFY_OT_render_dataset,
    operators.OPACIFY_OT_cancel_render,
    operators.OPACIFY_OT_opacify_scene,
    panel.OPACIFY_PT_main,
)

_register, _unregister = bpy.utils.register_classes_factory(CLASSES)


def register():
    _register()
    bpy.types.Scene.opacify = bpy.props.PointerProperty(type=properties.OPACIFY_PG_settings)


def unregister():
    operators.cancel_all_jobs()
    del bpy.types.Scene.opacify
    _unregister()
