"""The scene description: plain, JSON-serializable data that every renderer adapter consumes.

A stored description (meta.json "scene") is enough to rebuild and re-render a sample exactly.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Matrix4 = list[list[float]]
RGBList = list[float]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Texture(Model):
    """A procedural texture on object coordinates (the table)."""

    pattern: Literal["plain", "checker", "noise", "wood", "marble", "tiles"]
    color_a: RGBList
    color_b: RGBList
    scale: float = 10.0
    distortion: float = 0.0


class Material(Model):
    """A Principled-style material. transparent == the glass family (transmission > 0)."""

    name: str
    transparent: bool
    base_color: RGBList = [0.8, 0.8, 0.8]
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    transmission: float = 0.0
    absorption_density: float = 0.0
    material_class: str = ""  # e.g. "glass", "plastic", "metal", "painted"
    texture: Texture | None = None


class SceneObject(Model):
    id: int  # instance id in mask_obj (1-based)
    name: str
    category: str  # vessel kind, "user", a distractor shape, or "table"
    transparent: bool  # has at least one transparent material
    mesh: str  # "meshes/<hash>.ply", object frame, per-face "part" -> materials index
    object_to_world: Matrix4
    parts: list[str]
    materials: list[Material]  # one per part
    source: dict = Field(default_factory=dict)  # vessel parameters or user mesh path


class Camera(Model):
    width: int
    height: int
    focal_mm: float
    sensor_width_mm: float
    sensor_height_mm: float = 24.0
    sensor_fit: Literal["AUTO", "HORIZONTAL", "VERTICAL"] = "AUTO"
    shift_x: float = 0.0
    shift_y: float = 0.0
    K: list[list[float]]
    cam_to_world: Matrix4  # OpenCV axes
    clip_start: float = 0.01
    clip_end: float = 100.0


class EnvironmentMap(Model):
    source: Literal["blender", "procedural", "folder", "scene"]  # "scene": a user's own world (add-on)
    name: str
    path: str  # absolute for blender/folder; dataset-relative "environments/<hash>.exr" for procedural
    rotation_deg: float
    strength: float
    params: dict = Field(default_factory=dict)


class RenderParams(Model):
    samples: int
    denoise: bool
    max_bounces: int
    transmission_bounces: int
    caustics: bool
    device: str
    seed: int  # Cycles noise seed, the same for both images of the pair


class SceneDescription(Model):
    key: str
    index: int  # sample index in the plan
    scene_index: int
    view_index: int
    seed: int  # recipe seed
    objects: list[SceneObject]
    camera: Camera
    environment: EnvironmentMap
    render: RenderParams
    opaque_target: Material  # replaces every transparent material in the opaque twin
    dropped: list[str] = Field(default_factory=list)  # objects that found no free spot, or broken meshes


def sample_key(scene_index: int, view_index: int) -> str:
    """Safe file name, no dots (webdataset splits keys at the first dot)."""
    return f"s{scene_index:07d}_v{view_index:03d}"
