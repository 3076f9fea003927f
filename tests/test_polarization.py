"""Mitsuba 3 polarization: pure mappings, physics sanity, closed-form Fresnel, and pixel alignment with Cycles."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh
from conftest import decode, render_fixture, tiny_recipe

from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.verify import verify
from generator.image_codecs import read_exr_bytes, write_exr
from generator.labels import polarization
from generator.render.mitsuba import scene_dict as mitsuba_scene
from generator.scene.description import Camera, EnvironmentMap, Material, RenderParams, SceneDescription, SceneObject
from generator.scene.objects.meshes import save_ply
from generator.scene.set import environments
from generator.scene.view.camera import intrinsics, look_at, opencv_to_mitsuba

# -- pure -------------------------------------------------------------------------------------


def test_polarizer_identities():
    rng = np.random.default_rng(0)
    s0 = rng.uniform(0, 2, (5, 6))
    dop, ang = rng.uniform(0, 1, s0.shape), rng.uniform(0, np.pi, s0.shape)
    s1, s2 = s0 * dop * np.cos(2 * ang), s0 * dop * np.sin(2 * ang)
    i = polarization.polarizer_images(s0, s1, s2)
    np.testing.assert_allclose(i["I0"] + i["I90"], s0, rtol=1e-5)
    np.testing.assert_allclose(i["I45"] + i["I135"], s0, rtol=1e-5)
    np.testing.assert_allclose(i["I0"] - i["I90"], s1, atol=1e-5)
    np.testing.assert_allclose(polarization.dolp(s0, s1, s2), dop, atol=1e-5)
    diff = np.angle(np.exp(2j * (polarization.aolp(s1, s2) - ang))) / 2
    np.testing.assert_allclose(diff, 0, atol=1e-5)
    raw = polarization.mosaic(i)
    assert raw[1, 1] == i["I0"][1, 1] and raw[0, 0] == i["I90"][0, 0]


def test_fresnel_dolp_is_one_at_brewster():
    assert polarization.fresnel_dolp(np.cos(np.arctan(1.5)), 1.5) == pytest.approx(1.0, abs=1e-9)
    assert polarization.fresnel_dolp(np.array(1.0), 1.5) == pytest.approx(0.0, abs=1e-3)


def test_plane_distance_round_trip():
    K = intrinsics(40, 30, 35, 36)
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 2, (30, 40)).astype(np.float32)
    n = rng.normal(size=(30, 40, 3))
    n[..., 2] = -np.abs(n[..., 2]) - 0.5  # facing the camera
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    d = polarization.plane_distance(depth, n, K)
    np.testing.assert_allclose(polarization.depth_from_plane_distance(d, n, K), depth, rtol=1e-4)


def blender_lookup_uv(d):
    """Cycles' direction_to_equirectangular of world direction d (u wrapping, v up)."""
    return 0.5 - np.arctan2(d[1], d[0]) / (2 * np.pi), np.arctan2(d[2], np.hypot(d[0], d[1])) / np.pi + 0.5


def mitsuba_lookup_uv(local):
    """Mitsuba's envmap lookup of a local direction (u, v up)."""
    return np.mod(np.arctan2(local[0], -local[2]) / (2 * np.pi), 1.0), 1 - np.arccos(local[1]) / np.pi


@pytest.mark.parametrize("rotation", [0.0, 37.0, 200.0])
def test_environment_rotation_matches_blender(rotation):
    rng = np.random.default_rng(2)
    to_world = mitsuba_scene.environment_to_world(rotation)[:3, :3]
    t = np.radians(rotation)
    rz = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    for d in rng.normal(size=(50, 3)):
        d /= np.linalg.norm(d)
        ub, vb = blender_lookup_uv(rz @ d)  # Blender's Mapping node rotates the lookup vector
        um, vm = mitsuba_lookup_uv(np.linalg.inv(to_world) @ d)
        assert np.angle(np.exp(2j * np.pi * (ub - um))) == pytest.approx(0, abs=1e-9)
        assert vb == pytest.approx(vm, abs=1e-9)


def test_material_mapping():
    glass = Material(name="glass", transparent=True, ior=1.52, transmission=1.0, roughness=0.0)
    frosted = glass.model_copy(update={"roughness": 0.3, "transmission": 0.6})
    metal = Material(name="metal", transparent=False, metallic=1.0, roughness=0.25)
    paint = Material(name="cap", transparent=False, base_color=[1, 0, 0], roughness=0.5)
    assert mitsuba_scene.bsdf_for(glass, "o")[0]["type"] == "dielectric"
    assert mitsuba_scene.bsdf_for(glass, "o")[0]["int_ior"] == 1.52
    blend = mitsuba_scene.bsdf_for(frosted, "o")[0]
    assert blend["type"] == "blendbsdf" and blend["bsdf_1"]["type"] == "roughdielectric"
    assert blend["bsdf_1"]["alpha"] == pytest.approx(0.09)
    assert mitsuba_scene.bsdf_for(metal, "o")[0]["type"] == "roughconductor"
    assert mitsuba_scene.bsdf_for(paint, "o")[0]["type"] == "pplastic"
    with pytest.raises(mitsuba_scene.MappingError, match="bottle_1 material 'glass'"):
        mitsuba_scene.bsdf_for(glass.model_copy(update={"roughness": float("nan")}), "bottle_1")


def test_sensor_dict_fov_and_flip():
    K = intrinsics(64, 48, 35, 36)
    c2w = look_at([0.5, -0.5, 0.5], [0, 0, 0])
    cam = Camera(width=64, height=48, focal_mm=35, sensor_width_mm=36, K=K.tolist(), cam_to_world=c2w.tolist())
    sensor = mitsuba_scene.sensor_dict(cam, spp=4, seed=1)
    assert sensor["fov"] == pytest.approx(np.degrees(2 * np.arctan(18 / 35)))
    to_world = np.array(sensor["to_world"])
    np.testing.assert_allclose(to_world[:3, 2], c2w[:3, 2])  # both look along their +Z
    np.testing.assert_allclose(to_world[:3, 0], -c2w[:3, 0])  # Mitsuba +X is image left
    np.testing.assert_allclose(opencv_to_mitsuba(to_world), c2w)


# -- real mitsuba -------------------------------------------------------------------------------

mi = pytest.importorskip("mitsuba")


@render_fixture(scope="session")
def polarized(tmp_path_factory):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        name="polar",
        samples=2,
        views_per_scene=1,
        outputs=["transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal", "stokes", "plane_distance"],
        render={"linear_exr": True},
        camera={"elevation_deg": [10, 16], "distance": [0.5, 0.6]},
        environment={"blender_weight": 1.0, "procedural_weight": 0.0},
        polarization={"samples": 16},
    )
    out = tmp_path_factory.mktemp("polarized")
    summary = run(recipe, out)
    assert summary.failed == 0, summary.failures
    return recipe, out, list(read_samples(out))


def stokes_of(sample):
    ch = read_exr_bytes(sample["stokes.exr"])
    return [ch[f"S{i}"] for i in range(4)]


def test_polarized_members_and_meta(polarized):
    recipe, root, samples = polarized
    assert verify(root) == []
    for s in samples:
        assert {"stokes.exr", "polarizers.exr", "dolp.exr", "aolp.exr", "plane_distance.exr"} <= set(s)
        meta = json.loads(s["meta.json"])["polarization"]
        assert meta["variant"].endswith("polarized") and "counter-clockwise" in meta["aolp_convention"]


def test_stokes_physics(polarized):
    for s in polarized[2]:
        s0, s1, s2, s3 = stokes_of(s)
        assert np.all(s0 >= -1e-6)
        pol = np.sqrt(s1**2 + s2**2 + s3**2)
        assert np.mean(s0 * (1 + 1e-3) + 1e-5 >= pol) > 0.999
        i = read_exr_bytes(s["polarizers.exr"])
        np.testing.assert_allclose(i["I0"] + i["I90"], s0, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(i["I45"] + i["I135"], s0, rtol=1e-4, atol=1e-6)
        dolp = read_exr_bytes(s["dolp.exr"])["DoLP"]
        assert dolp.min() >= 0 and dolp.max() <= 1
        aolp = read_exr_bytes(s["aolp.exr"])["AoLP"]
        assert aolp.min() >= 0 and aolp.max() < np.pi


def test_plane_distance_recovers_depth(polarized):
    for s in polarized[2]:
        d = decode(s)
        meta = d["meta"]
        D = read_exr_bytes(s["plane_distance.exr"])["D"]
        depth = polarization.depth_from_plane_distance(D, d["normal"], np.array(meta["K"]))
        surface = d["depth"] > 0
        np.testing.assert_allclose(depth[surface], d["depth"][surface], rtol=1e-3)


def test_alignment_with_cycles(polarized):
    """Mitsuba's depth of the same scene matches Cycles': same silhouettes (to 1 px), same depth."""
    import cv2

    from generator.render.mitsuba.stokes import MitsubaRenderer

    recipe, root, samples = polarized
    renderer = MitsubaRenderer(root, spp=4)
    try:
        for s in samples:
            d = decode(s)
            out = renderer.render(SceneDescription.model_validate(d["meta"]["scene"]))
            cy, mt, ids = d["depth"], out.depth, d["mask_obj"]
            both = (cy > 0) & (mt > 0)
            assert np.median(np.abs(mt[both] - cy[both]) / cy[both]) < 0.005
            # pixels that disagree lie within one pixel of a silhouette: an instance boundary or a
            # depth step (a rim in front of the vessel's inside) in Cycles' labels
            bad = (np.abs(mt - cy) > 0.05 * np.maximum(cy, mt)) | ((cy > 0) != (mt > 0))
            kernel = np.ones((3, 3), np.uint8)
            id_edges = cv2.morphologyEx(ids, cv2.MORPH_GRADIENT, kernel) > 0
            step = cv2.dilate(cy, kernel) - cv2.erode(cy, kernel) > 0.05 * cy
            near_edge = cv2.dilate((id_edges | step).astype(np.uint8), kernel) > 0
            assert bad.mean() < 0.05
            assert np.all(near_edge[bad]), f"{np.sum(bad & ~near_edge)} misaligned pixels away from silhouettes"
    finally:
        renderer.close()


def test_environment_alignment_with_cycles(polarized):
    """Background pixels: Mitsuba's S0 equals Cycles' linear luminance of the same rotated HDR."""
    for s in polarized[2]:
        d = decode(s)
        bg = d["mask_obj"] == 0
        assert bg.sum() > 30, "the test recipe must show some environment"
        cycles = read_exr_bytes(s["transparent.exr"])
        lum = cycles["RGB"] @ np.array([0.2126, 0.7152, 0.0722])
        s0 = stokes_of(s)[0]
        ratio = np.median(s0[bg] / np.maximum(lum[bg], 1e-6))
        assert ratio == pytest.approx(1.0, abs=0.1)
        assert np.corrcoef(s0[bg], lum[bg])[0, 1] > 0.9


def test_add_stokes_to_existing_dataset(rendered, tmp_path):
    from generator.cli import main

    _, root, _ = rendered
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    before = {s["__key__"]: s for s in read_samples(copy)}
    assert main(["add", str(copy), "--outputs", "stokes"]) == 0
    assert verify(copy) == []
    manifest = read_manifest(copy)
    assert "stokes" in manifest["recipe"]["outputs"] and "stokes.exr" in manifest["members"]
    after = list(read_samples(copy))
    assert [s["__key__"] for s in after] == list(before)
    for s in after:
        for member in ("transparent.png", "depth.exr", "mask_obj.png"):
            assert s[member] == before[s["__key__"]][member]  # Cycles images untouched
        assert "polarization" in json.loads(s["meta.json"])
    assert main(["add", str(copy), "--outputs", "stokes"]) == 0  # a second add is a no-op
    assert read_manifest(copy)["shards"] == manifest["shards"]


@pytest.mark.render
def test_fresnel_sphere(tmp_path):
    """Smooth black dielectric sphere under uniform white light: DoLP follows Fresnel at the incidence
    angle of the rendered normal, and AoLP is perpendicular to the projected normal."""
    from generator.render.mitsuba.stokes import MitsubaRenderer

    ior = 1.5
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    sphere.apply_translation([0, 0, 0.1])
    mesh = "meshes/" + save_ply(sphere, np.zeros(len(sphere.faces), np.uint8), tmp_path / "meshes")
    write_exr(tmp_path / "white.exr", {"RGB": np.ones((16, 32, 3), np.float32)})
    w, h = 64, 64
    K = intrinsics(w, h, 50, 36)
    c2w = look_at([0.0, -0.6, 0.25], [0, 0, 0.1])
    black = Material(name="black_plastic", transparent=False, base_color=[0, 0, 0], roughness=0.0, ior=ior)
    desc = SceneDescription(
        key="sphere",
        index=0,
        scene_index=0,
        view_index=0,
        seed=0,
        objects=[
            SceneObject(
                id=1,
                name="sphere",
                category="sphere",
                transparent=False,
                mesh=mesh,
                object_to_world=np.eye(4).tolist(),
                parts=["body"],
                materials=[black],
            )
        ],
        camera=Camera(width=w, height=h, focal_mm=50, sensor_width_mm=36, K=K.tolist(), cam_to_world=c2w.tolist()),
        environment=EnvironmentMap(
            source="folder",
            name="white",
            path="white.exr",  # under the dataset dir
            rotation_deg=0,
            strength=1.0,
        ),
        render=RenderParams(
            samples=1, denoise=False, max_bounces=4, transmission_bounces=4, caustics=False, device="cpu", seed=0
        ),
        opaque_target=Material(name="opaque_target", transparent=False, metallic=1.0),
    )
    renderer = MitsubaRenderer(tmp_path, spp=32, max_depth=4)
    out = renderer.render(desc)
    renderer.close()
    s0, s1, s2 = (out.stokes[..., i] for i in range(3))
    n_cam = out.normal_world @ c2w[:3, :3]  # R^T n
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    view = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    cos_i = -np.sum(n_cam * view, axis=-1)
    inner = (out.depth > 0) & (cv2_erode(out.depth > 0)) & (cos_i > 0.15) & (cos_i < 0.98)
    assert inner.sum() > 300
    expected = polarization.fresnel_dolp(cos_i[inner], ior)
    dolp = polarization.dolp(s0, s1, s2)[inner]
    assert np.median(np.abs(dolp - expected)) < 0.03
    assert np.percentile(np.abs(dolp - expected), 90) < 0.1
    # reflected light is polarized perpendicular to the plane of incidence
    normal_angle = np.arctan2(-n_cam[..., 1], n_cam[..., 0])  # image-plane direction, CCW as displayed
    expected_aolp = np.mod(normal_angle + np.pi / 2, np.pi)[inner]
    err = np.abs(np.angle(np.exp(2j * (polarization.aolp(s1, s2)[inner] - expected_aolp)))) / 2
    strong = dolp > 0.2
    assert np.degrees(np.median(err[strong])) < 3.0


def cv2_erode(mask):
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


def test_no_variant_error_names_the_fix(monkeypatch):
    from generator.render.mitsuba import stokes

    mi, _ = stokes.import_mitsuba()
    monkeypatch.setattr(mi, "variants", lambda: [])
    with pytest.raises(polarization.PolarizationUnavailable, match="libllvm19|pip install mitsuba"):
        stokes.choose_variant(False)


def test_environment_pool_has_bpy_hdris():
    assert environments.blender_hdris(), "bpy ships studio-light HDRIs; the polarized tests use them"


def test_loader_reads_polarization_members(polarized):
    """generator.train.loader decodes the Mitsuba members of real renders with the documented dtype/shape."""
    from generator.train.loader import iter_samples

    _, root, raw = polarized
    samples = list(
        iter_samples(root, modalities=["transparent", "stokes", "polarizers", "dolp", "aolp", "plane_distance"])
    )
    assert len(samples) == len(raw)
    for s, r in zip(samples, raw, strict=True):
        h, w = s["transparent"].shape[:2]
        assert s["stokes"].shape == (h, w, 4) and s["stokes"].dtype == np.float32
        np.testing.assert_array_equal(s["stokes"][..., 0], read_exr_bytes(r["stokes.exr"])["S0"])
        assert s["polarizers"].shape == (h, w, 4)
        assert s["dolp"].shape == (h, w) and s["aolp"].shape == (h, w) and s["plane_distance"].shape == (h, w)
