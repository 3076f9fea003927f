"""Raw render passes -> the labels trainers read, in pure numpy/OpenCV (no bpy, no mitsuba).

Masks, per-object composition, simulated sensor depth, polarization maths and inpainting.
"""
