"""Blender Cycles, the main renderer: the only package (with the add-on) that imports bpy."""
