"""Differences between Blender 4.5 LTS and 5.0 APIs, kept in one place."""

from __future__ import annotations

import bpy

IS_5 = bpy.app.version >= (5, 0, 0)

# (Render Layers socket, file-output item name, socket kind); 5.0 renamed the index sockets
PASS_SOCKETS = (
    ("Image", "Image", "RGBA"),
    ("Depth", "Depth", "FLOAT"),
    ("Normal", "Normal", "VECTOR"),
    ("Object Index" if IS_5 else "IndexOB", "IndexOB", "FLOAT"),
    ("Material Index" if IS_5 else "IndexMA", "IndexMA", "FLOAT"),
)


def node_tree(idblock):
    """The shader node tree of a material or world (use_nodes is implied in 5.0)."""
    if not IS_5:
        idblock.use_nodes = True
    elif idblock.node_tree is None:  # pragma: no cover - 5.0 creates it on demand
        idblock.use_nodes = True
    return idblock.node_tree


def file_output_tree(scene):
    """(tree, render-layers node, multilayer EXR file-output node) of the scene compositor."""
    if IS_5:
        tree = bpy.data.node_groups.new("opacify_compositor", "CompositorNodeTree")
        scene.compositing_node_group = tree
    else:
        scene.use_nodes = True
        tree = scene.node_tree
        tree.nodes.clear()
    render_layers = tree.nodes.new("CompositorNodeRLayers")
    render_layers.scene = scene  # else it shows the context scene's layers
    file_output = tree.nodes.new("CompositorNodeOutputFile")
    file_output.format.file_format = "OPEN_EXR_MULTILAYER"
    if not IS_5:
        file_output.layer_slots.clear()
        # 4.x needs a Composite node for the compositor to run at all.
        composite = tree.nodes.new("CompositorNodeComposite")
        tree.links.new(render_layers.outputs["Image"], composite.inputs["Image"])
    return tree, render_layers, file_output


def remove_compositor(scene) -> None:
    """Free the compositor node tree file_output_tree made for `scene`."""
    if IS_5 and scene.compositing_node_group is not None:
        bpy.data.node_groups.remove(scene.compositing_node_group)


def set_file_output_path(node, scene, directory: str, name: str) -> str:
    """Point the file-output node at directory/name; returns the file it writes per render."""
    if IS_5:
        node.directory, node.file_name = directory, name
        return f"{directory}/{name}.exr"
    node.base_path = f"{directory}/{name}"  # 4.x appends the frame number
    return f"{directory}/{name}{scene.frame_current:04d}.exr"


def link_file_output(tree, socket, node, name: str, kind: str) -> None:
    if IS_5:
        node.file_output_items.new(kind, name)
    else:
        node.layer_slots.new(name)
    tree.links.new(socket, node.inputs[name])


def set_principled(bsdf, *, base_color, metallic, roughness, ior, transmission) -> None:
    inputs = bsdf.inputs
    inputs["Base Color"].default_value = (*base_color, 1.0)
    inputs["Metallic"].default_value = metallic
    inputs["Roughness"].default_value = roughness
    inputs["IOR"].default_value = ior
    inputs["Transmission Weight"].default_value = transmission


def forget_light_sampling(scene) -> None:
    """After a render with another world and lights (the IR pair), 4.5 with persistent data keeps the
    light sampling it built for them: the next colour render is the same picture with other noise. A
    fresh Cycles session (turning the flag off frees the kept one) makes it the render it would be
    without the IR pair; 5.0 rebuilds what changed by itself."""
    if not IS_5 and scene.render.use_persistent_data:
        scene.render.use_persistent_data = False
        scene.render.use_persistent_data = True
