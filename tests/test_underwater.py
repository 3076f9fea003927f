"""Underwater scenes: the water volume, the caustics light and the flat-port housing
(Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations")."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import PLATE, decode, render_fixture, tiny_recipe
from test_lens import _cast_rays

from generator.dataset.reader import read_samples
from generator.image_codecs import decode_png
from generator.labels import per_object as compose
from generator.recipe import RecipeError
from generator.scene.assets import NamingStore
from generator.scene.description import Camera, Distortion, Housing
from generator.scene.sampling import describe, sample_scene
from generator.scene.set import markers
from generator.scene.view import lens
from generator.scene.view.camera import pixel_rays, project

N_WATER = 1.333
CLEAR = {"pool": {"absorption": [0.35, 0.06, 0.03], "scattering": [0.02, 0.02, 0.025], "turbidity": [1, 1]}}


def snell_rays(air_xy: np.ndarray, n: float) -> np.ndarray:
    """Normalized air-side ray coordinates -> water side, by the vector form of Snell's law at a
    plane with normal -z facing the incoming ray (independent of generator.scene.view.lens)."""
    i = np.column_stack([air_xy, np.ones(len(air_xy))])
    i /= np.linalg.norm(i, axis=1, keepdims=True)
    eta, cos_i = 1.0 / n, i[:, 2]
    t = eta * i + (eta * cos_i - np.sqrt(1 - eta**2 * (1 - cos_i**2)))[:, None] * np.array([0, 0, -1.0])
    return t[:, :2] / t[:, 2:3]


def _camera(w=96, h=72, f=80.0, distortion=None):
    K = [[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]]
    return Camera(
        width=w,
        height=h,
        focal_mm=35,
        sensor_width_mm=35.0 * w / f,
        K=K,
        cam_to_world=np.eye(4).tolist(),
        distortion=distortion or Distortion(),
        housing=Housing(ior=N_WATER),
    )


# -- pure ------------------------------------------------------------------------------------
def test_port_rays_follow_snells_law_and_project_back():
    cam = _camera(distortion=Distortion(model="opencv", coeffs=[-0.1, 0.02, 0.0, 0.0, 0.0]))
    u, v = np.meshgrid(np.arange(0, 96, 5.0), np.arange(0, 72, 5.0))
    uv = np.column_stack([u.ravel(), v.ravel()])
    xy, ok = pixel_rays(uv, cam)
    assert ok.all()
    air = cv2.undistortPoints(uv.reshape(-1, 1, 2), np.array(cam.K), np.array(cam.distortion.coeffs)).reshape(-1, 2)
    np.testing.assert_allclose(xy, snell_rays(air, N_WATER), atol=1e-6)
    # a point anywhere along the water ray lands back on its pixel
    points = np.column_stack([xy, np.ones(len(xy))]) * np.linspace(0.3, 5.0, len(xy))[:, None]
    np.testing.assert_allclose(project(points, cam.K, cam.distortion, cam.housing), uv, atol=1e-4)
    # the port magnifies: the water field of view is narrower than the lens's (about 1/n paraxially)
    assert np.abs(xy).max() < np.abs(air).max() / N_WATER * 1.0001
    # beyond the critical angle no air ray reaches a water point
    assert np.isnan(project(np.array([[2.0, 0.0, 1.0]]), cam.K, None, cam.housing)).all()


@pytest.mark.parametrize(
    "distortion",
    [
        None,
        Distortion(model="opencv", coeffs=[-0.08, 0.01, 0.0005, -0.0005, 0.0]),
        Distortion(model="fisheye", coeffs=[0.02, -0.01, 0.0, 0.0]),
    ],
    ids=["pinhole", "opencv", "fisheye"],
)
def test_water_calibration_approximates_the_port(distortion):
    """The in-water calibration (K with f x n, the lens's model refitted) reprojects like the exact
    port model, to a fraction of a pixel at a moderate field of view (~50 degrees across here)."""
    cam = _camera(w=640, h=480, f=530.0, distortion=distortion)
    cal = lens.water_calibration(cam)
    assert cal["K"][0][0] == pytest.approx(530.0 * N_WATER) and cal["K"][0][2] == cam.K[0][2]
    assert cal["distortion"]["model"] == (distortion.model if distortion else "opencv")
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [639, 479], (200, 2))
    xy, _ = pixel_rays(uv, cam)
    points = np.column_stack([xy, np.ones(len(xy))]) * rng.uniform(0.5, 5, (200, 1))
    fitted = project(points, cal["K"], Distortion(**cal["distortion"]))
    err = np.linalg.norm(fitted - uv, axis=1)
    assert err.max() < max(3 * cal["max_px"], 0.05) and cal["rms_px"] < 0.1, (err.max(), cal)
    # a pinhole with f x n alone (the paraxial rule) is off by pixels at the image edge
    paraxial = project(points, cal["K"], None if distortion is None else distortion)
    assert np.linalg.norm(paraxial - uv, axis=1).max() > 1.0


def test_recipe_checks_underwater_combinations():
    with pytest.raises(RecipeError) as err:
        tiny_recipe(underwater={"enabled": True}, outputs=["transparent", "stokes"])
    assert err.value.problems[0][0] == "outputs" and "stokes" in str(err.value)
    with pytest.raises(RecipeError) as err:
        tiny_recipe(underwater={"enabled": True, "waters": {}})
    assert err.value.problems[0][0] == "underwater.waters"
    with pytest.raises(RecipeError) as err:
        tiny_recipe(underwater={"enabled": True, "waters": {"x": {"absorption": [0.1, -1, 0.1]}}})
    assert err.value.problems[0][0].startswith("underwater.waters.x.absorption")
    with pytest.raises(RecipeError) as err:
        tiny_recipe(outputs=["transparent", "augmented"])
    assert "markers.enabled" in str(err.value)


def test_water_leaves_the_rest_of_the_scene_unchanged():
    dry = tiny_recipe(markers=PLATE)
    wet = tiny_recipe(markers=PLATE, underwater={"enabled": True})
    for scene in range(2):
        a, b = (describe(r, sample_scene(r, scene, NamingStore()), 1) for r in (dry, wet))
        assert a.water is None and a.camera.housing is None and "water" not in a.model_dump()
        assert [o.model_dump() for o in a.objects] == [o.model_dump() for o in b.objects]
        assert a.camera.cam_to_world == b.camera.cam_to_world and a.environment == b.environment
        assert b.camera.housing == Housing(ior=1.333)
        lo, hi = np.array(b.water.box_min), np.array(b.water.box_max)
        eye = np.array(b.camera.cam_to_world)[:3, 3]
        assert np.all(lo < eye) and np.all(eye < hi), "camera outside the water"
        assert b.water.name in ("pool", "lake") and 0.5 <= b.water.turbidity <= 2.0


@pytest.mark.render
def test_water_volume_absorbs_each_channel():
    """The Cycles water shader: an emitter seen through L metres of absorbing water keeps
    exp(-sigma_a * L) of each channel (Beer-Lambert, computed here)."""
    import bpy

    from generator.render.cycles import compat
    from generator.render.cycles.materials import water_volume
    from generator.scene.description import Water

    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene
    s.render.engine, s.cycles.samples, s.cycles.device = "CYCLES", 8, "CPU"
    s.render.resolution_x, s.render.resolution_y = 32, 24
    s.view_settings.view_transform = "Standard"
    s.world = bpy.data.worlds.new("black")
    compat.node_tree(s.world).nodes["Background"].inputs["Strength"].default_value = 0.0
    length = 2.0
    bpy.ops.mesh.primitive_plane_add(size=20, location=(0, 0, -length))
    emitter = bpy.data.materials.new("emitter")
    tree = compat.node_tree(emitter)
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(tree.nodes.new("ShaderNodeEmission").outputs[0], out.inputs["Surface"])
    bpy.context.object.data.materials.append(emitter)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    s.collection.objects.link(cam)
    s.camera = cam

    def mean_rgb():
        s.render.filepath = "/tmp/opacify_water_test.exr"
        s.render.image_settings.file_format, s.render.image_settings.color_depth = "OPEN_EXR", "32"
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(s.render.filepath)
        rgb = np.array(img.pixels[:]).reshape(24, 32, 4)[..., :3].mean((0, 1))
        bpy.data.images.remove(img)
        return rgb

    air = mean_rgb()
    sigma = np.array([0.35, 0.06, 0.03])
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0, 0, -length / 2))
    box = bpy.context.object
    box.scale = (30, 30, length + 1.0)
    water = bpy.data.materials.new("water")
    water_volume(
        compat.node_tree(water),
        Water(
            name="t",
            ior=1.333,
            absorption=list(sigma),
            scattering=[0, 0, 0],
            turbidity=0,
            anisotropy=0,
            box_min=[0] * 3,
            box_max=[1] * 3,
        ),
    )
    box.data.materials.append(water)
    np.testing.assert_allclose(mean_rgb() / air, np.exp(-sigma * length), rtol=0.03)
    bpy.ops.wm.read_factory_settings(use_empty=True)


# -- real renders ----------------------------------------------------------------------------
def _recipe(**over):
    base = dict(
        samples=1,
        views_per_scene=1,
        markers=PLATE,
        render={"width": 128, "height": 96, "samples": 16},
        camera={"distance": [0.45, 0.5], "elevation_deg": [55, 65], "focal_mm": [24, 24], "look_at_jitter": 0.0},
        transparent={"count": [1, 2], "height": [0.05, 0.07]},
        distractors={"count": [0, 0]},
        outputs=["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "per_object", "augmented"],
    )
    base.update(over)
    return tiny_recipe(**base)


@render_fixture(scope="module")
def underwater(tmp_path_factory):
    """The same scene in air, under water with caustics, and under water without them."""
    from generator.run.pipeline import run

    variants = {
        "air": _recipe(),
        # a fixed light, whatever the water stream draws: 12 cm cells, and dim enough that its lines
        # do not saturate the 8-bit image
        "caustics": _recipe(
            underwater={
                "enabled": True,
                "waters": CLEAR,
                "caustics": {"probability": 1.0, "power_w": 300.0, "cell_m": 0.12, "sharpness": 12.0},
            }
        ),
        "plain": _recipe(underwater={"enabled": True, "waters": CLEAR, "caustics": {"probability": 0.0}}),
    }
    out = {}
    for name, recipe in variants.items():
        root = tmp_path_factory.mktemp(f"uw_{name}")
        summary = run(recipe, root)
        assert summary.failed == 0, summary.failures
        raw = next(iter(read_samples(root)))
        out[name] = (root, decode(raw) | {"per_object": compose.read_per_object(raw)})
    return out


def test_per_object_passes_compose_to_the_full_scene_under_water(underwater):
    """Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", Eq. 1-3, through
    the water and the port: D = min_n I_n and S = argmin_n I_n equal
    the full scene's depth and ids (away from silhouettes), with no holes from the medium."""
    from scipy.ndimage import binary_erosion

    _, s = underwater["caustics"]
    ids, depths = s["per_object"]
    D, M, S = compose.compose(depths, ids)
    interior = np.zeros(D.shape, bool)
    for i in np.unique(s["mask_obj"]):
        interior |= binary_erosion(s["mask_obj"] == i, iterations=1)
    assert np.mean(S[interior] == s["mask_obj"][interior]) > 0.995
    same = interior & (S == s["mask_obj"])
    assert np.median(np.abs(D[same] - s["depth"][same]) / s["depth"][same]) < 1e-4
    np.testing.assert_array_equal(M[interior], (s["depth"] > 0)[interior])


def test_underwater_labels_match_a_ray_cast_through_the_port(underwater):
    root, s = underwater["caustics"]
    meta = s["meta"]
    assert meta["housing"] == {"model": "flat_port", "ior": 1.333}
    assert meta["water"]["name"] == "pool" and meta["water"]["caustics"] is True
    assert meta["scene"]["camera"]["housing"] == meta["housing"]
    h, w = meta["height"], meta["width"]
    K = np.array(meta["K"])
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    air = np.column_stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]])
    depth, ids = _cast_rays(root, meta, snell_rays(air, N_WATER))
    depth, ids = depth.reshape(h, w), ids.reshape(h, w)
    same = (ids > 0) & (ids == s["mask_obj"])
    assert same.sum() > 0.97 * (ids > 0).sum(), f"ids agree on {same.sum()} of {(ids > 0).sum()}"
    rel = np.abs(s["depth"][same] - depth[same]) / depth[same]
    assert np.median(rel) < 1e-3 and np.percentile(rel, 90) < 1e-2
    # without the port's refraction the ray cast disagrees: the check has teeth
    _, pin_ids = _cast_rays(root, meta, air)
    objects = np.isin(s["mask_obj"], [o["id"] for o in meta["objects"] if o["category"] != "table"])
    assert np.mean(pin_ids.reshape(h, w)[objects] == s["mask_obj"][objects]) < 0.9
    # the medium leaves no holes in the labels (Cycles takes depth and ids from the first sample)
    np.testing.assert_array_equal(s["depth"] > 0, s["mask_obj"] > 0)
    assert (s["mask_obj"] > 0).mean() > 0.9


def test_water_colours_the_image_and_caustics_pattern_the_table(underwater):
    air, wet, plain = (underwater[k][1] for k in ("air", "caustics", "plain"))
    # red is absorbed most (0.35/m against 0.03/m for blue): the image turns blue-green
    ratio = lambda img: img[..., 0].mean() / img[..., 2].mean()  # noqa: E731
    assert ratio(plain["transparent"].astype(float)) < 0.85 * ratio(air["transparent"].astype(float))
    # the caustics light draws a web of bright lines on the table: much more fine structure there
    table = next(o["id"] for o in wet["meta"]["objects"] if o["category"] == "table")

    def structure(s):
        gray = cv2.cvtColor(s["transparent"], cv2.COLOR_RGB2GRAY).astype(np.float32)
        smooth = cv2.GaussianBlur(gray, (0, 0), 1.0)  # keep lines, drop per-pixel path-tracing noise
        detail = smooth - cv2.GaussianBlur(smooth, (0, 0), 4.0)
        inside = cv2.erode((s["mask_obj"] == table).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        return detail[inside].std() / max(gray[inside].mean(), 1.0)

    assert structure(wet) > 1.5 * structure(plain), (structure(wet), structure(plain))
    # water changes the image, never the geometry: the same labels with and without caustics
    for name in ("mask_obj", "mask_tr", "depth"):
        np.testing.assert_array_equal(wet[name], plain[name])


def _detect(sample):
    meta = sample["meta"]
    detected = markers.detect(sample["transparent"], meta["markers"]["dictionary"])
    recorded = {k["id"]: np.array(k["corners_world"]) for k in meta["markers"]["markers"]}
    return [i for i, _ in detected], [c for _, c in detected], recorded


def pnp_errors(sample) -> tuple[float, float, int]:
    """The paper's pose tracking under water: detected corners -> air rays (cv2.undistortPoints with
    the recorded K and distortion) -> water rays (Snell at the port) -> PnP RANSAC. Returns the
    rotation error (deg), translation error (fraction of the camera distance), markers found."""
    meta = sample["meta"]
    found, corners, recorded = _detect(sample)
    if len(found) < 3:
        return float("inf"), float("inf"), len(found)
    obj = np.concatenate([recorded[i] for i in found])
    img = np.concatenate([c.reshape(4, 2) for c in corners])
    air = cv2.undistortPoints(img.reshape(-1, 1, 2), np.array(meta["K"]), np.array(meta["distortion"]["coeffs"]))
    rays = snell_rays(air.reshape(-1, 2), meta["housing"]["ior"]) if meta.get("housing") else air.reshape(-1, 2)
    eye3, none = np.eye(3), np.zeros(5)
    ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, rays, eye3, none, reprojectionError=2.0 / meta["K"][0][0])
    assert ok
    rvec, tvec = cv2.solvePnPRefineLM(obj, rays, eye3, none, rvec, tvec)
    w2c = np.linalg.inv(np.array(meta["cam_to_world"]))
    R = cv2.Rodrigues(rvec)[0]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R.T @ w2c[:3, :3]) - 1) / 2, -1, 1))))
    eye = -R.T @ tvec.ravel()
    true_eye = np.array(meta["cam_to_world"])[:3, 3]
    plate = np.array(meta["markers"]["plate_to_world"])[:3, 3]
    return angle, float(np.linalg.norm(eye - true_eye) / np.linalg.norm(true_eye - plate)), len(found)


def pnp_recipe(turbidity: float = 1.0, samples: int = 2, spp: int = 16):
    # 16 spp: at 8 a view's noise can move single corners enough to cross the 0.5 % bound (seed 1:
    # 0.51 % with Blender's automatic HDR map, 0.53 % with a 1024 one); at 16, 0.15-0.39 % over 3 seeds
    water = {
        "pool": {
            "absorption": [0.35, 0.06, 0.03],
            "scattering": [0.02, 0.02, 0.025],
            "turbidity": [turbidity, turbidity],
        }
    }
    return tiny_recipe(
        samples=samples,
        views_per_scene=samples,
        markers=PLATE,
        render={"width": 640, "height": 480, "samples": spp},
        camera={
            "distance": [0.5, 0.6],
            "elevation_deg": [60, 75],
            "focal_mm": [20, 20],
            "look_at_jitter": 0.0,
            "distortion": {"model": "opencv", "coeffs": [-0.08, 0.01, 0.0005, -0.0005, 0.0]},
        },
        transparent={"count": [1, 1], "height": [0.05, 0.07], "decorations": {}},
        distractors={"count": [0, 0]},
        environment={"strength": [1.0, 1.2]},
        underwater={"enabled": True, "waters": water, "caustics": {"probability": 0.0}},
        outputs=["transparent", "mask_obj"],
    )


@pytest.mark.render
def test_pnp_recovers_the_camera_pose_under_clear_water(tmp_path):
    """The marker tracking of Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations" on
    a 640x480 render under clear water, through the flat port and
    a distorting lens: rotation error < 0.5 deg, translation error < 0.5 % of the camera distance."""
    from generator.run.pipeline import run

    summary = run(pnp_recipe(), tmp_path)
    assert summary.failed == 0, summary.failures
    for s in (decode(x) for x in read_samples(tmp_path)):
        angle, rel, found = pnp_errors(s)
        print(f"under water: {found} markers, rotation error {angle:.3f} deg, translation {100 * rel:.3f} %")
        assert found >= 6 and angle < 0.5 and rel < 0.005, (found, angle, rel)
        # the toolkit's own tracker (markers.camera_pose_from_image, through camera.pixel_rays) agrees
        meta = s["meta"]
        estimate, n = markers.camera_pose_from_image(s["transparent"], meta)
        plate = np.array(meta["markers"]["plate_to_world"])[:3, 3]
        lib_angle, lib_rel = markers.pose_error(estimate, np.array(meta["cam_to_world"]), plate)
        assert n == found and abs(lib_angle - angle) < 0.02 and abs(lib_rel - rel) < 2e-4
        # the recorded in-water calibration works with plain cv2.solvePnP (no port model needed)
        cal = meta["water_calibration"]
        found_ids, corners, recorded = _detect(s)
        obj = np.concatenate([recorded[i] for i in found_ids])
        img = np.concatenate([c.reshape(4, 2) for c in corners])
        K_w, D_w = np.array(cal["K"]), np.array(cal["distortion"]["coeffs"])
        ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, img, K_w, D_w, reprojectionError=2.0)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K_w, D_w, rvec, tvec)
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        cal_angle, cal_rel = markers.pose_error(np.linalg.inv(w2c), np.array(meta["cam_to_world"]), plate)
        assert ok and cal_angle < 0.5 and cal_rel < 0.01, (cal_angle, cal_rel, cal["rms_px"])


def test_augmented_image_removes_the_plate_and_keeps_the_objects(underwater):
    _, s = underwater["air"]
    meta = s["meta"]
    aug = decode_png(_member(underwater["air"][0], s["__key__"], "augmented.png"))
    plate = np.array(meta["augmented"]["removed_ids"])
    keep = np.array(meta["augmented"]["kept_ids"])
    assert meta["augmented"]["inpainter"] == "telea" and len(plate) == 1 and len(keep) >= 1
    inner = lambda ids: cv2.erode(np.isin(s["mask_obj"], ids).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # noqa: E731
    img, aug = s["transparent"].astype(float), aug.astype(float)
    # objects unchanged, plate gone: its black-and-white markers replaced by smooth fill
    assert np.abs(aug[inner(keep)] - img[inner(keep)]).max() <= 1.0
    plate_px = inner(plate)
    gray = lambda a: a.mean(-1)  # noqa: E731
    assert gray(aug)[plate_px].std() < 0.5 * gray(img)[plate_px].std()
    # the markers no longer decode
    found, _, _ = _detect({"meta": meta, "transparent": aug.astype(np.uint8)})
    assert len(found) == 0


def _member(root, key, name):
    return next(x for x in read_samples(root) if x["__key__"] == key)[name]
