"""What is rendered, as pure data: the scene description and everything that draws or builds it.

Top level: `description` holds the JSON-serialisable `SceneDescription` every sample stores in
meta.json (the contract between sampling and the renderers); `sampling` draws one from a recipe and
a seed; `assets` the content-named asset stores (meshes/, environments/, textures/) of a dataset.
The parts are drawn and built by four subpackages:

    objects/  what is placed and labelled: vessels, user meshes, their solid contents and liquids
    set/      the world around them: HDR environments, table/room surfaces, room, lights, pose plate
    layout/   where the objects come to rest: footprints (placement rest) and physics (drop / pile)
    view/     the camera: the OpenCV camera model, lens distortion, framing

Layers, top to bottom (a module imports only its own subpackage or lower layers; `|` separates
siblings that do not import each other; pyproject.toml's "scene layers" contract checks it):

    sampling > assets > objects | set > layout | view > description

No bpy here.
"""
