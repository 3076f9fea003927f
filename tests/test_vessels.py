import json

import numpy as np
import pytest
import trimesh

from generator.scene.objects.vessels import CAP_KINDS, OPAQUE_PARTS, VESSEL_KINDS, Vessel, make_vessel

ALL_DECOS = {name: 1.0 for name in OPAQUE_PARTS}
CASES = [(0.08, 0.001), (0.2, 0.003), (0.3, 0.006)]


def ray_hits(mesh, origin, direction):
    """Sorted hit distances of one ray with every triangle (Moller-Trumbore, numpy only)."""
    tri = mesh.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = (e1 * p).sum(1)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - tri[:, 0]
    u = (s * p).sum(1) * inv
    q = np.cross(s, e1)
    v = (q * direction).sum(1) * inv
    t = (e2 * q).sum(1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.unique(np.round(t[hit], 9))


@pytest.fixture(scope="module")
def vessels():
    out = {}
    for kind in VESSEL_KINDS:
        for i, (h, w) in enumerate(CASES):
            out[kind, i] = make_vessel(kind, np.random.default_rng(100 + i), h, w)
    return out


@pytest.mark.parametrize("kind", VESSEL_KINDS)
@pytest.mark.parametrize("case", range(len(CASES)))
def test_closed_oriented_solid(vessels, kind, case):
    v = vessels[kind, case]
    m = v.mesh
    assert isinstance(v, Vessel)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0
    assert m.area_faces.min() > 1e-12  # no degenerate faces
    assert m.vertices[:, 2].min() == 0.0
    assert m.vertices[:, 2].max() == pytest.approx(CASES[case][0], abs=1e-12)
    assert v.params["height"] == CASES[case][0]
    assert np.abs(m.vertices[:, :2].mean(0)).max() < 1e-6  # centred on the axis
    assert v.parts == ["body"] and v.face_part.dtype == np.uint8
    assert len(v.face_part) == len(m.faces) and not v.face_part.any()
    json.dumps(v.params)


@pytest.mark.parametrize("kind", VESSEL_KINDS)
def test_open_with_real_wall(vessels, kind):
    v = vessels[kind, 1]
    m, h, wall = v.mesh, v.params["height"], v.params["wall"]
    # much less material than the filled silhouette: it is hollow
    assert m.volume < 0.35 * np.pi * v.params["radius"] ** 2 * h
    # a ray straight down the axis enters through the open top and first hits the inner floor
    floor = v.params["floor_z"]
    assert 0 < floor < 0.7 * h
    hits = ray_hits(m, np.array([0, 0, 2 * h]), np.array([0, 0, -1.0]))
    assert hits[0] == pytest.approx(2 * h - floor, abs=1e-9)
    # a horizontal ray through the cavity crosses outer and inner wall on each side, >= wall apart
    z = floor + 0.5 * (h - floor) if kind != "wine_glass" else h - 0.2 * (h - floor)
    hits = ray_hits(m, np.array([-1.0, 1e-5, z]), np.array([1.0, 0, 0]))
    assert len(hits) == 4
    assert hits[1] - hits[0] >= 0.95 * wall and hits[3] - hits[2] >= 0.95 * wall


@pytest.mark.parametrize("kind", VESSEL_KINDS)
def test_deterministic(kind):
    a = make_vessel(kind, np.random.default_rng(7), 0.15, 0.002, ALL_DECOS)
    b = make_vessel(kind, np.random.default_rng(7), 0.15, 0.002, ALL_DECOS)
    c = make_vessel(kind, np.random.default_rng(8), 0.15, 0.002, ALL_DECOS)
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    assert a.mesh.faces.tobytes() == b.mesh.faces.tobytes()
    assert a.face_part.tobytes() == b.face_part.tobytes() and a.params == b.params
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.array_equal(a.mesh.vertices, c.mesh.vertices)


@pytest.mark.parametrize("kind", VESSEL_KINDS)
@pytest.mark.parametrize("seed", range(3))
def test_decorations(kind, seed):
    v = make_vessel(kind, np.random.default_rng(seed), 0.18, 0.002, ALL_DECOS)
    expected = ["body"] + [p for p in OPAQUE_PARTS if p != "cap" or kind in CAP_KINDS]
    assert v.parts == expected
    assert v.face_part.max() == len(v.parts) - 1
    counts = np.bincount(v.face_part, minlength=len(v.parts))
    assert (counts > 0).all()  # every listed part has faces, body still present
    assert set(v.params["decorations"]) == set(expected[1:])
    cap = v.parts.index("cap") if "cap" in v.parts else -1
    body_faces = v.face_part != cap
    # label/block/base only re-tag the body shell: its faces stay one closed surface
    shell = trimesh.Trimesh(v.mesh.vertices, v.mesh.faces[body_faces], process=False)
    shell.remove_unreferenced_vertices()
    assert shell.is_watertight
    json.dumps(v.params)


@pytest.mark.parametrize("kind", CAP_KINDS)
def test_cap_sits_on_neck(kind):
    v = make_vessel(kind, np.random.default_rng(3), 0.2, 0.002, {"cap": 1.0})
    assert v.parts == ["body", "cap"]
    m = v.mesh
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    cap = v.face_part == 1
    cap_v = m.vertices[np.unique(m.faces[cap])]
    body_v = m.vertices[np.unique(m.faces[~cap])]
    assert cap_v[:, 2].max() > 0.2 and body_v[:, 2].max() == pytest.approx(0.2)
    # the cap's inner skirt clears the neck: no body vertex is inside the cap's radius band
    r_body = np.hypot(body_v[:, 0], body_v[:, 1])
    in_skirt = body_v[:, 2] >= cap_v[:, 2].min()
    assert r_body[in_skirt].max() < v.params["decorations"]["cap"]["inner_radius"]


@pytest.mark.parametrize("kind", [k for k in VESSEL_KINDS if k not in CAP_KINDS])
def test_no_cap_without_neck(kind):
    v = make_vessel(kind, np.random.default_rng(0), 0.15, 0.002, {"cap": 1.0})
    assert v.parts == ["body"]


def test_label_and_block_are_partial():
    for seed in range(5):
        v = make_vessel("bottle", np.random.default_rng(seed), 0.25, 0.002, {"label": 1.0, "block": 1.0})
        for part in ("label", "block"):
            if part in v.parts:
                n = (v.face_part == v.parts.index(part)).sum()
                assert 0 < n < 0.5 * len(v.face_part)


def test_zero_probability_and_bad_input():
    v = make_vessel("jar", np.random.default_rng(0), 0.1, 0.002, {p: 0.0 for p in OPAQUE_PARTS})
    assert v.parts == ["body"]
    with pytest.raises(ValueError):
        make_vessel("teapot", np.random.default_rng(0), 0.1, 0.002)
    with pytest.raises(ValueError):
        make_vessel("cup", np.random.default_rng(0), 0.1, 0.002, {"sticker": 1.0})


def test_wall_clamped_for_narrow_neck():
    v = make_vessel("bottle", np.random.default_rng(0), 0.08, 0.02)
    assert v.params["wall"] < 0.02 and v.mesh.is_watertight and v.mesh.volume > 0
