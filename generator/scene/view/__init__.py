"""The camera of each view: its model, its lens and how it frames the scene.

`camera` is the OpenCV camera model (Blender-derived intrinsics, look-at poses, projection both
ways through the lens and a flat-port housing; the Blender camera is converted there and nowhere
else); `lens` renders a distorted lens (a wider pinhole render warped) and writes the meta.json lens
entries; `framing` measures how a view frames the scene (recipe `camera.framing`; sampling draws).

Above `description` only: no objects, set or layout here.
"""
