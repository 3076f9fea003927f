"""The panel's settings, stored per scene."""

import bpy


class OPACIFY_PG_settings(bpy.types.PropertyGroup):
    recipe: bpy.props.StringProperty(
        name="Recipe", subtype="FILE_PATH", description="YAML dataset recipe (e.g. recipes/quickstart.yaml)"
    )
    output: bpy.props.StringProperty(name="Output", subtype="DIR_PATH", description="Dataset folder")
    samples: bpy.props.IntProperty(name="Samples", default=8, min=1, description="Samples to render")
    seed: bpy.props.IntProperty(name="Seed", default=0, min=0, description="Recipe seed")
    override_resolution: bpy.props.BoolProperty(name="Resolution", default=False)
    width: bpy.props.IntProperty(name="Width", default=640, min=8, max=8192)
    height: bpy.props.IntProperty(name="Height", default=480, min=8, max=8192)
    override_render_samples: bpy.props.BoolProperty(name="Render samples", default=False)
    render_samples: bpy.props.IntProperty(name="Cycles samples", default=64, min=1)
    overwrite: bpy.props.BoolProperty(
        name="Overwrite", default=False, description="Replace an existing dataset instead of resuming it"
    )
    preview_index: bpy.props.IntProperty(name="Preview sample", default=0, min=0)
    metal_color: bpy.props.FloatVectorProperty(
        name="Metal colour", subtype="COLOR", size=3, min=0, max=1, default=(0.8, 0.8, 0.8)
    )
    metal_roughness: bpy.props.FloatProperty(name="Metal roughness", default=0.25, min=0, max=1)
    progress: bpy.props.FloatProperty(name="Progress", default=0, min=0, max=1, subtype="FACTOR")
    status: bpy.props.StringProperty(name="Status", default="")
