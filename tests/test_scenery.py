"""A place, not a void: the material library, user PBR sets, the room around a
table on legs, area / spot lights, and their Mitsuba mirror. Geometry checked on the stored meshes;
every family rendered with the real Cycles."""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from pbr_files import write_pbr_set

from generator.recipe import SURFACE_FAMILIES, RecipeError, load_recipe, recipe_from_dict
from generator.render.mitsuba.scene_dict import light_dict
from generator.rng import rng_for
from generator.scene import sampling
from generator.scene.assets import DatasetStore, NamingStore
from generator.scene.objects.meshes import load_ply
from generator.scene.set import pbr, room, surfaces

ROOT = Path(__file__).parent.parent
ROOM = {"room": {"enabled": True, "size": [3.0, 4.0]}, "camera": {"distance": [0.5, 1.0]}}


def _describe(recipe, store, scenes=3, views=2):
    out = []
    for i in range(scenes):
        build = sampling.sample_scene(recipe, i, store)
        out += [sampling.describe(recipe, build, v) for v in range(views)]
    return out


def test_library_is_data_and_matches_the_recipe_names():
    lib = surfaces.families()
    assert tuple(lib) == SURFACE_FAMILIES and len(lib) >= 10
    raw = yaml.safe_load((ROOT / "assets/materials.yaml").read_text())
    for name, family in lib.items():
        assert set(family.covers) <= set(surfaces.PLACES), name
        for key in ("scale", "roughness", "bump", "detail"):
            lo, hi = getattr(family, key)
            assert lo <= hi, (name, key)
        for colour in (family.color_a, family.color_b):
            assert all(0 <= v <= 1 for r in colour.values() for v in r), name
        assert raw[name]["description"]
    for place in surfaces.PLACES:  # every surface of a scene has families to draw from
        assert any(place in f.covers for f in lib.values()), place


def test_drawn_surfaces_follow_the_places_and_are_seeded():
    settings = recipe_from_dict({}).surfaces
    lib = surfaces.families()
    for place in surfaces.PLACES:
        drawn = [surfaces.sample_surface(rng_for(1, k), place, settings, NamingStore()) for k in range(30)]
        assert all(place in lib[m.surface.family].covers for m in drawn), place
        again = surfaces.sample_surface(rng_for(1, 0), place, settings, NamingStore())
        assert again == drawn[0]
    only = settings.model_copy(update={"families": ["brick"]})
    assert (
        surfaces.sample_surface(rng_for(2), "table", only, NamingStore()).surface.family == "brick"
    )  # no table family left: any


def test_pbr_sets_in_both_namings(tmp_path):
    write_pbr_set(tmp_path / "acg", "Tiles012_1K-PNG")
    haven = tmp_path / "haven"
    haven.mkdir()
    for token in ("diff_1k", "rough_1k", "nor_dx_1k", "disp_1k"):
        (haven / f"wood_floor_deck_{token}.jpg").write_bytes(b"x")
    sets, problems = pbr.find_sets(tmp_path)
    assert problems == []
    by_name = {s.name: s for s in sets}
    assert set(by_name["Tiles012_1K-PNG"].maps) == {"color", "roughness", "normal", "displacement"}
    assert by_name["wood_floor_deck"].normal_convention == "dx"
    assert by_name["wood_floor_deck"].maps["color"].name == "wood_floor_deck_diff_1k.jpg"


def test_incomplete_or_empty_pbr_folders_are_named(tmp_path):
    write_pbr_set(tmp_path, "Bricks001", leave_out=("roughness",))
    sets, problems = pbr.find_sets(tmp_path)
    assert sets == [] and len(problems) == 1
    assert "Bricks001" in problems[0] and "roughness" in problems[0] and str(tmp_path) in problems[0]
    (tmp_path / "empty").mkdir()
    assert "no PBR maps" in pbr.find_sets(tmp_path / "empty")[1][0]
    assert "not a folder" in pbr.find_sets(tmp_path / "missing")[1][0]


def test_a_user_pbr_folder_is_picked_up_copied_and_recorded(tmp_path):
    folder = write_pbr_set(tmp_path / "pbr", "Planks001_1K-PNG").parent
    write_pbr_set(folder, "Broken002", leave_out=("normal",))
    corrupt = write_pbr_set(folder, "Corrupt003")
    (corrupt / "Corrupt003_Roughness.png").write_bytes(b"not a png")
    recipe = recipe_from_dict(
        {**ROOM, "table": {"surface": "library"}, "surfaces": {"pbr_folders": [str(folder)], "pbr_probability": 1.0}}
    )
    surfaces.pbr_sets.cache_clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        desc = _describe(recipe, DatasetStore(tmp_path / "data"), scenes=1, views=1)[0]
    assert any("Broken002" in str(w.message) and "normal" in str(w.message) for w in caught)
    assert any("Corrupt003_Roughness.png does not decode" in str(w.message) for w in caught)
    table = next(o for o in desc.objects if o.category == "table").materials[0]
    assert table.surface.family == "pbr" and table.surface.source.endswith("Planks001_1K-PNG")
    original = folder / "Planks001_1K-PNG" / "Planks001_1K-PNG_Color.png"
    copy = tmp_path / "data" / table.surface.maps["color"]
    assert copy.read_bytes() == original.read_bytes()
    assert set(table.surface.maps) == {"color", "roughness", "normal", "displacement"}
    assert table.base_color == pytest.approx(surfaces.mean_color(original))  # the Mitsuba fallback
    stored = json.loads(desc.model_dump_json())
    assert stored["objects"][-1]["category"] == "room"
    assert all(m["surface"]["family"] == "pbr" for m in stored["objects"][-1]["materials"][:2])


def test_a_pbr_folder_without_images_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("no maps")
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"surfaces": {"pbr_folders": [str(tmp_path)]}})
    assert err.value.problems[0][0] == "surfaces.pbr_folders.0"


ASSET_NAME = re.compile(r"^(meshes|environments|textures)/[0-9a-f]{16}\.\w+$")


def _canonical(value, names: dict):
    """A description's JSON made machine-independent: floats to 8 significant digits (OpenBLAS picks
    its kernels by CPU, so a pose differs in the last bits, 1e-14 relative, between an AMD Zen and
    an Intel machine), and content-named assets by their order of first use (a mesh's name hashes
    its vertex bytes)."""
    if isinstance(value, dict):
        return {k: _canonical(v, names) for k, v in value.items()}
    if isinstance(value, list):
        return [_canonical(v, names) for v in value]
    if isinstance(value, float):
        return float(f"{value:.8g}")
    if isinstance(value, str) and ASSET_NAME.match(value):
        return names.setdefault(value, f"asset-{len(names)}")
    return value


@pytest.mark.slow
def test_without_room_lights_or_library_descriptions_are_unchanged():
    """Shipped recipes that use no room, lights or library describe their first scenes exactly as
    before those existed (hashes taken at ad771cf, the same scenes as at 0355f63): the set's draws
    come from their own stream. The render quality (quickstart sets its own) is a render setting,
    not the scene, so it stays out of the hash."""
    golden = {
        "quickstart": "eb8b9fe5d8496672",
        "marker_plate": "9801d3dd42a6b491",
        "polarization_bottles": "aed720f1f92d2c8c",
        "depth_completion": "03e3cb09bcc301cc",
    }
    for name, expected in golden.items():
        recipe = load_recipe(ROOT / f"recipes/{name}.yaml")
        h, names = hashlib.sha256(), {}
        for desc in _describe(recipe, NamingStore(), scenes=4, views=1):
            scene = json.loads(desc.model_dump_json())
            scene["render"].pop("quality", None)
            h.update(json.dumps(_canonical(scene, names), sort_keys=True).encode())
        assert h.hexdigest()[:16] == expected, name


def test_the_room_encloses_every_camera_and_the_table_stands_on_its_floor(tmp_path):
    recipe = recipe_from_dict({**ROOM, "lights": {"count": [2, 2]}, "samples": 12, "views_per_scene": 3})
    store = DatasetStore(tmp_path)
    for desc in _describe(recipe, store, scenes=4, views=3):
        r = desc.room
        lo = np.subtract(r["centre"], np.divide(r["size"], 2))
        hi = np.add(r["centre"], np.divide(r["size"], 2))
        eye = np.asarray(desc.camera.cam_to_world)[:3, 3]
        assert np.all(eye[:2] > lo) and np.all(eye[:2] < hi) and -r["table_height"] < eye[2], (eye, r)
        meshes = {o.category: o for o in desc.objects}
        vertices, faces, part = load_ply(tmp_path / meshes["room"].mesh)
        floor = vertices[np.unique(faces[part == meshes["room"].parts.index("floor")])]
        assert floor[:, 2].max() == pytest.approx(-r["table_height"], abs=1e-6)
        table, _, _ = load_ply(tmp_path / meshes["table"].mesh)
        assert table[:, 2].min() == pytest.approx(-r["table_height"], abs=1e-6)  # legs on the floor
        assert table[:, 2].max() == pytest.approx(0.0, abs=1e-6)  # the top where objects rest
        walls = trimesh.Trimesh(vertices, faces[part == meshes["room"].parts.index("wall")])
        assert np.all(walls.bounds[0][:2] < lo + 1e-6) and np.all(walls.bounds[1][:2] > hi - 1e-6)
        if r["window"]:  # the opening: a ray from the room centre through it meets no wall
            window = r["window"]
            z = -r["table_height"] + window["sill"] + window["height"] / 2
            along = (window["from"] + window["to"]) / 2
            k = ("south", "north", "west", "east").index(window["wall"])
            axis = 0 if k < 2 else 1
            target = np.zeros(3)
            target[axis], target[1 - axis], target[2] = (
                along,
                (lo if k % 2 == 0 else hi)[1 - axis] - 0.5 * (1 if k % 2 == 0 else -1),
                z,
            )
            origin = np.array([*np.add(lo, hi) / 2, z])
            origin[axis] = along
            hits = walls.ray.intersects_any([origin], [target - origin])
            assert not hits[0], "the window is an opening in its wall"
        assert len(desc.lights) == 2
        for light in desc.lights:
            assert np.all(np.asarray(light.position[:2]) > lo) and np.all(np.asarray(light.position[:2]) < hi)
            assert np.linalg.norm(light.target[:2]) < 0.5 and max(light.color) == pytest.approx(1.0)


@pytest.mark.slow
def test_the_report_counts_placement_room_families_and_poses():
    from generator.report.scene_stats import pose_class, rows, scene_stats

    recipe = recipe_from_dict({**ROOM, "table": {"surface": "library"}, "placement": {"mode": "drop"}})
    metas = []
    for desc in _describe(recipe, NamingStore(), scenes=3, views=2):
        scene = json.loads(desc.model_dump_json())
        metas.append({"scene_index": desc.scene_index, "scene": scene, "objects": scene["objects"]})
    stats = scene_stats(metas)
    assert stats["scenes"] == 3 and stats["placement"] == {"drop": 3} and stats["rooms"] == 3
    objects = [o for m in metas[::2] for o in m["objects"] if o["category"] not in ("table", "room")]
    assert stats["objects"] == len(objects)  # one count per scene, not per view
    assert sum(stats["poses"].values()) == pytest.approx(1.0)
    assert set(stats["families"]) >= {"table", "floor", "wall"}
    assert all(f in surfaces.families() for c in stats["families"].values() for f in c)
    lying = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    assert pose_class(0.0) == "upright" and pose_class(90.0) == "lying" and pose_class(170.0) == "inverted"
    assert pose_class(40.0) == "leaning" and pose_class(40.0, touches=False) == "tilted"
    assert (
        scene_stats(
            [{"scene_index": 0, "scene": {}, "objects": [{"category": "cup", "object_to_world": lying.tolist()}]}]
        )["poses"]["lying"]
        == 1.0
    )
    assert any(r["what"] == "placement" and "drop 100%" in r["value"] for r in rows(stats))


def test_blackbody_colours_run_from_warm_to_cool():
    warm, white, cool = room.blackbody(2700), room.blackbody(6500), room.blackbody(12000)
    assert warm[0] == 1.0 and warm[2] < 0.3
    assert min(white) > 0.85
    assert cool[2] == 1.0 and cool[0] < 0.8


def test_lights_mirror_into_mitsuba_aimed_at_their_target():
    recipe = recipe_from_dict({"lights": {"count": [3, 3], "kinds": ["area"]}})
    desc = _describe(recipe, NamingStore(), scenes=1, views=1)[0]
    for light in desc.lights:
        d = light_dict(light)
        m = np.asarray(d["to_world"])
        aim = np.subtract(light.target, light.position)
        assert np.dot(m[:3, 2], aim / np.linalg.norm(aim)) == pytest.approx(1.0)  # the rectangle's normal
        assert np.linalg.norm(m[:3, 0]) == pytest.approx(light.size / 2)
        area = light.size**2
        assert d["emitter"]["radiance"]["value"][0] == pytest.approx(light.color[0] * light.power_w / (np.pi * area))
    spot = light_dict(desc.lights[0].model_copy(update={"kind": "spot", "spot_angle_deg": 60.0}))
    assert spot["type"] == "spot" and spot["cutoff_angle"] == 30.0


@pytest.mark.parametrize(
    "settings, field",
    [
        ({"room": {"enabled": True, "size": [2.0, 3.0]}, "camera": {"distance": [0.5, 1.2]}}, "room.size"),
        ({"room": {"enabled": True}, "underwater": {"enabled": True}}, "room.enabled"),
        ({"surfaces": {"families": ["velvet"]}}, "surfaces.families.0"),
        ({"surfaces": {"families": []}}, "surfaces.families"),
        ({"lights": {"count": [2, 1]}}, "lights.count"),
        ({"lights": {"kinds": ["point"]}}, "lights.kinds.0"),
        ({"table": {"surface": "carpet"}}, "table.surface"),
    ],
)
def test_bad_set_settings_name_the_field(settings, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict(settings)
    assert field in [p[0] for p in err.value.problems], err.value


# -- the real Cycles ---------------------------------------------------------------------------


def _render_plane(material, dataset_dir: Path, size=(64, 48), light="sun") -> np.ndarray:
    """A 1 m plane with `material` under a sun (or a description `Light`, or none) and a grey sky,
    seen from above at 45 degrees."""
    bpy = pytest.importorskip("bpy")
    from generator.render.cycles.materials import make_material
    from generator.render.cycles.surfaces import add_box_uvs, add_surface, needs_uvs

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.use_denoising = 8, False
    scene.render.resolution_x, scene.render.resolution_y = size
    mesh = bpy.data.meshes.new("plane")
    mesh.from_pydata([(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)], [], [(0, 1, 2, 3)])
    mat = make_material("m", material)
    if material.surface is not None:
        from generator.render.cycles import compat

        add_surface(compat.node_tree(mat), material, dataset_dir)
    if needs_uvs([material]):
        add_box_uvs(mesh)
    mesh.materials.append(mat)
    plane = bpy.data.objects.new("plane", mesh)
    scene.collection.objects.link(plane)
    if light == "sun":
        sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
        sun.data.energy, sun.rotation_euler = 3.0, (0.5, 0.2, 0.0)
        scene.collection.objects.link(sun)
    elif light is not None:
        from generator.render.cycles.materials import scene_lights

        scene_lights(scene, [light])
    world = bpy.data.worlds.new("w")
    world.color = (0.2, 0.2, 0.2) if light == "sun" else (0.01, 0.01, 0.01)
    scene.world = world
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.location, cam.rotation_euler = (0, -0.55, 0.55), (np.radians(45), 0, 0)
    cam.data.lens = 30
    scene.collection.objects.link(cam)
    scene.camera = cam
    path = dataset_dir / "plane.png"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    import cv2

    image = cv2.imread(str(path)).astype(np.float64)
    if os.environ.get("OPACIFY_KEEP_RENDERS"):  # look at them: OPACIFY_KEEP_RENDERS=folder
        cv2.imwrite(str(Path(os.environ["OPACIFY_KEEP_RENDERS"]) / f"{material.name}.png"), image)
    return image


@pytest.mark.render
def test_every_family_renders_and_differs_from_the_others(tmp_path):
    settings = recipe_from_dict({}).surfaces
    images = {}
    for k, family in enumerate(SURFACE_FAMILIES):
        only = settings.model_copy(update={"families": [family]})
        material = surfaces.sample_surface(rng_for(3, k), "table", only, NamingStore())
        images[family] = _render_plane(material, tmp_path)
    folder = write_pbr_set(tmp_path / "pbr").parent
    pbr_only = settings.model_copy(update={"pbr_folders": [folder], "pbr_probability": 1.0})
    surfaces.pbr_sets.cache_clear()
    images["pbr"] = _render_plane(
        surfaces.sample_surface(rng_for(3), "table", pbr_only, DatasetStore(tmp_path)), tmp_path
    )
    for name, image in images.items():
        assert 3 < image.mean() < 252, (name, image.mean())  # lit, neither black nor blown out
    names = list(images)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            diff = np.abs(images[a] - images[b]).mean()
            assert diff > 2.0, f"{a} and {b} render alike (mean abs difference {diff:.2f} of 255)"
    patterned = [n for n in ("wood", "marble", "tiles", "brick", "terrazzo", "granite", "pbr")]
    for name in patterned:  # a pattern, not a flat colour: pixels vary across the plane
        grey = images[name].mean(2)[12:36, 16:48]
        assert grey.std() > 1.5, (name, grey.std())


@pytest.mark.render
def test_a_spot_light_lights_its_target(tmp_path):
    from generator.scene.description import Light, Material

    grey = Material(name="grey", transparent=False, base_color=[0.5, 0.5, 0.5], roughness=0.8)
    dark = _render_plane(grey, tmp_path, size=(64, 48), light=None)
    spot = Light(kind="spot", position=[0.0, 0.0, 0.6], target=[0.0, 0.0, 0.0], power_w=30.0, size=0.01,
                 spot_angle_deg=20.0, color=[1.0, 1.0, 1.0], temperature_k=6500.0)  # fmt: skip
    lit = _render_plane(grey, tmp_path, size=(64, 48), light=spot).mean(2) - dark.mean(2)
    assert lit.max() > 40, lit.max()  # a bright disc ...
    y, x = np.unravel_index(lit.argmax(), lit.shape)
    assert abs(x - 32) < 8 and abs(y - 24) < 12, (x, y)  # ... where the light points (the plane's centre)
    assert np.percentile(lit, 10) < 5  # the cone's outside stays dark
