"""What is rendered, as pure data: the scene description and everything that draws or builds it.

`description` holds the JSON-serialisable `SceneDescription` every sample stores in meta.json;
`sampling` draws one from a recipe and a seed; `placement`, `vessels`, `markers`, `environments`
and `meshes` supply its parts; `camera` and `lens` hold the OpenCV camera model. No bpy here.
"""
