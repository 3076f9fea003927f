"""Opacify: paired transparent / opaque-metallic renders with labels.

Importing this package never imports bpy or mitsuba; only the renderer adapters do.
"""

__version__ = "0.1.0"
