"""What is rendered, as pure data: the scene description and everything that draws or builds it.

`description` holds the JSON-serialisable `SceneDescription` every sample stores in meta.json;
`sampling` draws one from a recipe and a seed; `placement`, `vessels`, `markers`, `environments`
and `meshes` supply its parts; `camera` is the OpenCV camera model (projection through lens and
port both ways), `lens` the distorted render's warp and meta.json lens entries; `assets` the asset
stores. No bpy here.
"""
