"""The scene description: plain, JSON-serializable data that every renderer adapter consumes.

A stored description (meta.json "scene") is enough to rebuild and re-render a sample exactly.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer

from generator.recipe import CONTENT_KINDS, Quality, RenderSettings

Matrix4 = list[list[float]]
RGBList = list[float]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _drop_unset_optional(data: dict, **defaults) -> dict:
    """Leave opt-in fields out of dumps while they hold their default, so descriptions (and
    meta.json) of recipes that do not use them stay byte-identical to before they existed."""
    for name, default in defaults.items():
        if name in data and data[name] == default:
            del data[name]
    return data


class Distortion(Model):
    """Lens distortion in OpenCV's conventions; K stays the pinhole matrix of the model.

    opencv: coeffs k1, k2, p1, p2[, k3[, k4, k5, k6]] (cv2.projectPoints);
    fisheye: coeffs k1, k2, k3, k4 (cv2.fisheye, equidistant)."""

    model: Literal["none", "opencv", "fisheye"] = "none"
    coeffs: list[float] = Field(default_factory=list)


class Housing(Model):
    """A flat-port housing: the lens looks from air through a thin, flat port (perpendicular to the
    optical axis, at the centre of projection) into a medium of refractive index `ior`. A camera-frame
    point in the water seen along a ray at angle theta_w to the axis lands where the pinhole lens (with
    `distortion`) images the air-side angle theta_a, sin(theta_a) = ior * sin(theta_w)."""

    model: Literal["flat_port"] = "flat_port"
    ior: float = 1.333


class ImageTexture(Model):
    """An image (dataset-relative, e.g. textures/<hash>.png) mapped on object x/y coordinates:
    the image's left/right edges at extent[0]/extent[2], bottom/top edges at extent[1]/extent[3]."""

    path: str
    extent: list[float]  # xmin, ymin, xmax, ymax in the object frame (metres)


class Texture(Model):
    """A procedural texture on object coordinates (the table)."""

    pattern: Literal["plain", "checker", "noise", "wood", "marble", "tiles"]
    color_a: RGBList
    color_b: RGBList
    scale: float = 10.0
    distortion: float = 0.0


class Surface(Model):
    """A surface of the material library: a procedural family (assets/materials.yaml, built from
    Blender shader nodes on object coordinates) or, family "pbr", a user PBR texture set."""

    family: str
    color_a: RGBList
    color_b: RGBList
    scale: float  # pattern repeats per metre (pbr: 1 / the metres one texture repeat covers)
    bump: float  # bump strength
    detail: float  # the family's own knob (grain distortion, vein turbulence, ...)
    offset: list[float]  # pattern offset (3): two draws of one family differ
    maps: dict[str, str] = Field(default_factory=dict)  # pbr: color/roughness/normal/... -> textures/<hash>.<ext>
    normal_convention: Literal["gl", "dx"] = "gl"  # pbr: dx maps' green channel is flipped when rendered
    source: str = ""  # pbr: the set's folder and name as found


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
    scattering_density: float = 0.0  # 1/m, volume scattering in the base colour (milk-like liquids)
    material_class: str = ""  # e.g. "glass", "plastic", "metal", "painted"
    texture: Texture | None = None
    image: ImageTexture | None = None  # e.g. the marker plate's ArUco texture
    surface: Surface | None = None  # a material-library surface (table.surface library, the room)

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        return _drop_unset_optional(handler(self), image=None, surface=None, scattering_density=0.0)


# object categories that are the set, not objects: not pose targets, not counted as objects in reports
SCENERY = ("table", "marker_plate", "container", "room")
# categories inside a vessel (SceneObject.inside): labelled in mask_content, not pose targets
CONTENTS = ("liquid", *CONTENT_KINDS)


class SceneObject(Model):
    id: int  # instance id (1-based): in mask_obj (a content: in mask_content; see `inside`)
    name: str
    category: str  # vessel kind, "user", a distractor shape, or one of SCENERY
    transparent: bool  # has at least one transparent material
    mesh: str  # "meshes/<hash>.ply", object frame, per-face "part" -> materials index
    object_to_world: Matrix4
    parts: list[str]
    materials: list[Material]  # one per part
    source: dict = Field(default_factory=dict)  # vessel parameters or user mesh path
    # a content (liquid, solid) of the vessel with this id: it shows as that id in mask_obj, as its own
    # in mask_content; one that reaches out of the vessel (a spoon) keeps its own id in mask_obj too
    inside: int | None = None
    reaches_out: bool = False

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        return _drop_unset_optional(handler(self), inside=None, reaches_out=False)

    @property
    def mask_id(self) -> int:
        """The id this object has in mask_obj: its vessel's for a content within it, else its own."""
        return self.id if self.reaches_out else self.inside or self.id


class FramingRecord(Model):
    """What framing (recipe `camera.framing`, docs/camera.md) chose for a view and achieved."""

    fill: float | None  # drawn image-height share of the objects' bounding sphere (None: fill off)
    fill_achieved: float | None  # the sphere's share from the kept camera (None: camera inside it)
    distance: float  # camera to the sphere's centre, metres
    radius: float  # the bounding sphere's radius, metres
    clamped: bool  # the distance for `fill` lay outside camera.distance and was clamped to it
    visible: float | None  # share of transparent surface points inside the image (None: no such objects)
    markers_in_view: int | None  # plate markers whole in the image, facing the camera (None: no plate)
    redraws: int  # views drawn after the first (at most max_redraws)
    kept: int  # which draw was kept: the first that met every minimum, else the best (0 = first)
    met: bool  # the kept view meets min_visible, min_markers and the fill range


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
    distortion: Distortion = Field(default_factory=Distortion)
    housing: Housing | None = None  # a flat port between lens and water (underwater scenes)
    framing: FramingRecord | None = None  # recipe camera.framing on: how the view was chosen

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        unset = {"distortion": {"model": "none", "coeffs": []}, "housing": None, "framing": None}
        return _drop_unset_optional(handler(self), **unset)


class EnvironmentMap(Model):
    """The HDR lighting the scene. `path` is portable (environments.resolve_environment finds the file):
    "blender:studiolights/world/<name>.exr" for bpy's studio lights, dataset-relative
    "environments/<hash>.<ext>" for procedural HDRs and the dataset's copies of user HDRIs."""

    source: Literal["blender", "procedural", "folder", "scene"]  # "scene": a user's own world (add-on)
    name: str  # the map's file name (blender, folder) or content name (procedural)
    path: str
    rotation_deg: float
    strength: float
    params: dict = Field(default_factory=dict)
    sha256: str = ""  # of the file's bytes (blender, folder): a different file under the same name is refused

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        return _drop_unset_optional(handler(self), sha256="")


class Caustics(Model):
    """A spot light under the water surface, pointing down, with a Voronoi-edge caustic pattern."""

    position: list[float]  # world, metres
    power_w: float
    scale: float  # pattern cells per unit of the light's direction vector (height / cell size)
    sharpness: float
    offset: list[float]  # pattern offset (3), so each scene's web differs


class Water(Model):
    """A homogeneous water volume: a box from the floor to the water surface, scene and camera inside."""

    name: str  # the recipe's water type
    ior: float
    absorption: RGBList  # 1/m per linear-RGB channel
    scattering: RGBList  # 1/m per channel, turbidity applied
    turbidity: float
    anisotropy: float
    box_min: list[float]  # world corners of the volume (metres)
    box_max: list[float]
    caustics: Caustics | None = None


class Light(Model):
    """An area or spot light aimed at `target` (Blender's conventions: power in W; an area light is
    a square of side `size`, a spot a cone of `spot_angle_deg` with a soft radius `size`)."""

    kind: Literal["area", "spot"]
    position: list[float]  # world, metres
    target: list[float]
    power_w: float
    size: float
    spot_angle_deg: float
    color: RGBList  # linear RGB of the colour temperature, max channel 1
    temperature_k: float


class RenderParams(Model):
    """The render settings of one sample: the recipe's `render` section less RECIPE_ONLY, plus the
    sample's noise seed and its per-object passes. `of` passes the settings through by name, so a
    render setting the renderers read is declared once more, here, and copied nowhere; one neither
    declared here nor in RECIPE_ONLY fails the first sample (extra fields are forbidden). Declare it
    with its default in `_serialize`'s list, or every stored description changes."""

    # recipe `render` settings that are not the sample's: the image size is the camera's (Camera
    # width / height), threads the worker's, linear_exr what the writer stores
    RECIPE_ONLY: ClassVar[frozenset[str]] = frozenset({"width", "height", "threads", "linear_exr"})

    samples: int
    denoise: bool
    max_bounces: int
    transmission_bounces: int
    caustics: bool
    device: str
    seed: int  # Cycles noise seed, the same for both images of the pair
    # also render each object alone: depth + visibility (Eq. 1-3 of Klein et al., "Monocular Underwater
    # Vision Pipeline for 6DoF Annotations")
    per_object: bool = False
    filter_width: float = 1.5  # Cycles pixel filter width (px); the RGB images' sharpness
    quality: Quality | None = None  # adaptive sampling, denoiser, the twin's light paths (None: Blender's defaults)

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        return _drop_unset_optional(handler(self), per_object=False, filter_width=1.5, quality=None)

    @property
    def settings(self) -> Quality:
        """The quality settings this sample renders with."""
        return self.quality or Quality()

    @classmethod
    def of(cls, settings: RenderSettings, *, seed: int, per_object: bool = False) -> RenderParams:
        """A sample's render parameters: `settings` (the recipe's `render`) as they are, but for
        RECIPE_ONLY, with the sample's noise `seed`. The default quality is recorded as None, so
        descriptions from before the quality settings stay byte-identical."""
        params = {name: value for name, value in settings if name not in cls.RECIPE_ONLY}
        if params["quality"] == Quality():
            params["quality"] = None
        return cls(**params, seed=seed, per_object=per_object)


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
    markers: dict | None = None  # the ArUco pose plate: dictionary, plate_to_world, markers [{id, corners_world}]
    water: Water | None = None  # underwater scenes
    # recipe placement.mode drop / pile: mode, container, friction, restitution, simulated seconds
    placement: dict | None = None
    lights: list[Light] = Field(default_factory=list)  # recipe lights: area / spot lights besides the HDR
    room: dict | None = None  # recipe room.enabled: size, wall height, table height, window, shelf

    @model_serializer(mode="wrap")
    def _serialize(self, handler):
        return _drop_unset_optional(handler(self), markers=None, water=None, placement=None, lights=[], room=None)


def sample_key(scene_index: int, view_index: int) -> str:
    """Safe file name, no dots (webdataset splits keys at the first dot)."""
    return f"s{scene_index:07d}_v{view_index:03d}"
