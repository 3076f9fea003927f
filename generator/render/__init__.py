"""Renderers: `base` (the Renderer protocol, its capabilities, the registry, RawRender; engine-free),
`cycles/` (Blender Cycles, imports bpy) and `mitsuba/` (polarization, imports mitsuba on first use).
Only the adapters import their engine; nothing else in `generator` does."""
