"""Dataset recipes: a validated YAML file of parameters and distributions (no code, no graph).

Every field of a recipe is declared once, in the pydantic models of this package, and
docs/recipe-reference.md is generated from them (generator/docgen.py walks `Recipe`'s fields, so
the reference follows the recipe's field order, not these modules). The package is the bottom
layer: it imports nothing from the rest of `generator`, so the names the later stages build on
(the vessel kinds, the sensor profiles) are declared here too. `base` holds the strict base model,
the errors and the range types; one module per group of recipe sections follows (`render`,
`camera`, `objects`, `scene`, `liquids`, `markers`, `underwater`, `sensor`, whose built-in depth
sensor profiles are the data file `sensor_profiles.toml`); `model` holds the top `Recipe` and the
checks that span sections; `loading` reads a recipe file safely. The section modules import only
`base`, `model` imports the sections and `loading` imports `model`: nothing imports back. Import
from the package itself: every public name is re-exported here.
"""

from generator.recipe.base import (
    RGB,
    CountRange,
    FieldProblem,
    IntRange,
    NonNegRange,
    Range,
    RecipeError,
    Strict,
    UnitRange,
    _as_range,
    _bounded,
)
from generator.recipe.camera import (
    TONE_CURVES,
    CameraSensor,
    CameraSettings,
    Exposure,
    Framing,
    LensDistortion,
    SensorNoise,
)
from generator.recipe.liquids import (
    CONTENT_DEFAULTS,
    CONTENT_KINDS,
    LIQUID_TYPES,
    ContentKind,
    Contents,
    Liquids,
    LiquidType,
)
from generator.recipe.loading import MAX_RECIPE_BYTES, MAX_YAML_NODES, load_recipe, recipe_from_dict
from generator.recipe.markers import ARUCO_DICTIONARIES, ARUCO_SIZES, Inpainting, Markers
from generator.recipe.model import DEFAULT_OUTPUTS, OUTPUTS, ROOM_MARGIN, Recipe
from generator.recipe.objects import (
    OPAQUE_PARTS,
    PRIMITIVES,
    VESSEL_KINDS,
    Distractors,
    OpaqueTarget,
    TransparentClass,
    TransparentObjects,
)
from generator.recipe.render import DENOISE_PREFILTERS, DENOISE_QUALITIES, LightPaths, Quality, RenderSettings
from generator.recipe.scene import (
    CONTAINER_KINDS,
    LIGHT_KINDS,
    SURFACE_FAMILIES,
    ContainerSettings,
    Environment,
    Lights,
    Placement,
    Room,
    Surfaces,
    Table,
)
from generator.recipe.sensor import (
    SENSOR_PROFILES,
    Polarization,
    SensorDepth,
    SensorProfile,
    StereoSettings,
    TransparentResponse,
)
from generator.recipe.underwater import CausticsLight, Coefficients, Underwater, WaterType

# `_as_range` and `_bounded` are re-exported for generator/docgen.py, which recognises the range fields by them
__all__ = [
    # base
    "RecipeError",
    "FieldProblem",
    "Strict",
    "Range",
    "IntRange",
    "NonNegRange",
    "UnitRange",
    "CountRange",
    "RGB",
    "_as_range",
    "_bounded",
    # render
    "DENOISE_PREFILTERS",
    "DENOISE_QUALITIES",
    "LightPaths",
    "Quality",
    "RenderSettings",
    # camera
    "LensDistortion",
    "TONE_CURVES",
    "Exposure",
    "SensorNoise",
    "CameraSensor",
    "Framing",
    "CameraSettings",
    # objects
    "VESSEL_KINDS",
    "OPAQUE_PARTS",
    "TransparentClass",
    "TransparentObjects",
    "OpaqueTarget",
    "PRIMITIVES",
    "Distractors",
    # scene
    "Table",
    "SURFACE_FAMILIES",
    "Surfaces",
    "Room",
    "LIGHT_KINDS",
    "Lights",
    "CONTAINER_KINDS",
    "ContainerSettings",
    "Placement",
    "Environment",
    # liquids
    "LiquidType",
    "LIQUID_TYPES",
    "Liquids",
    "CONTENT_KINDS",
    "ContentKind",
    "CONTENT_DEFAULTS",
    "Contents",
    # markers
    "ARUCO_SIZES",
    "ARUCO_DICTIONARIES",
    "Markers",
    "Inpainting",
    # underwater
    "Coefficients",
    "WaterType",
    "CausticsLight",
    "Underwater",
    # sensor
    "Polarization",
    "SensorProfile",
    "SENSOR_PROFILES",
    "TransparentResponse",
    "StereoSettings",
    "SensorDepth",
    # model
    "OUTPUTS",
    "DEFAULT_OUTPUTS",
    "Recipe",
    "ROOM_MARGIN",
    # loading
    "MAX_RECIPE_BYTES",
    "MAX_YAML_NODES",
    "load_recipe",
    "recipe_from_dict",
]
