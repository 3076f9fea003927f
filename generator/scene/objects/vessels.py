"""Procedural vessel library: thick-walled surfaces of revolution built with numpy + trimesh.

A vessel is described by an outer radius function r(z) on [0, height]. The inner wall is the
outer region eroded by a disc of radius `wall` (so the wall is >= wall everywhere and can never
self-intersect), cut by a floor plane at the base thickness. The closed (r, z) profile
axis -> bottom -> outer wall -> rim -> inner wall -> floor -> axis is revolved around +Z, giving
a watertight, outward-oriented mesh with its base centred on the origin at z = 0.
No bpy, no global random state: every draw comes from the passed np.random.Generator.
One module on purpose: the vessel kinds are one family (a profile function each) sharing the
erode/revolve/part-labelling machinery above them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from generator.recipe import OPAQUE_PARTS, VESSEL_KINDS

CAP_KINDS = ("bottle", "jar", "flask")  # kinds with a neck a cap can sit on

_MIN_WALL = 3e-4  # thinner walls are not manufacturable and break the erosion sampling
_CAP_GAP = 3e-4  # air gap so the cap never shares or crosses the vessel surface

# profile point labels (which part of the closed profile a point belongs to)
_AXIS_BOTTOM, _OUTER, _INNER, _AXIS_TOP = 0, 1, 2, 3
# per-face region labels
REGION_BOTTOM, REGION_OUTER, REGION_RIM, REGION_INNER, REGION_FLOOR = 0, 1, 2, 3, 4


CAVITY_GAP = 1e-4  # the cavity solid stays this far inside the inner wall and above the floor (m)


@dataclass
class Vessel:
    mesh: trimesh.Trimesh  # all parts merged in one mesh (object frame)
    face_part: np.ndarray  # uint8 per face: index into `parts`
    parts: list[str]  # parts[0] == "body"
    params: dict  # JSON-serializable description of the sampled vessel
    cavity: trimesh.Trimesh | None = None  # the inside, floor to rim, CAVITY_GAP inside the walls (contents)


# ---------------------------------------------------------------------------------------------
# 1-D curve helpers


def _ease(t: np.ndarray, mode: str) -> np.ndarray:
    """Easing from 0 to 1; 'ell' starts horizontal (dr/dz inf) and ends vertical (dr/dz 0)."""
    if mode == "cos":
        return 0.5 - 0.5 * np.cos(np.pi * t)
    if mode == "ell":
        return np.sqrt(np.clip(1.0 - (1.0 - t) ** 2, 0.0, 1.0))
    return t  # "lin"


def _knot_curve(kz, kr, modes) -> Callable[[np.ndarray], np.ndarray]:
    """Piecewise r(z) through knots (kz, kr) with one easing mode per interval."""
    kz, kr = np.asarray(kz, float), np.asarray(kr, float)

    def r_of_z(z):
        z = np.asarray(z, float)
        i = np.clip(np.searchsorted(kz, z, side="right") - 1, 0, len(kz) - 2)
        t = np.clip((z - kz[i]) / (kz[i + 1] - kz[i]), 0.0, 1.0)
        f = np.zeros_like(t)
        for j, mode in enumerate(modes):
            m = i == j
            f[m] = _ease(t[m], mode)
        return kr[i] + (kr[i + 1] - kr[i]) * f

    return r_of_z


def _round_bottom(r_of_z, c: float):
    """Round the outer bottom edge with a quarter circle of radius c (bottom disc shrinks by c)."""
    if c <= 0:
        return r_of_z

    def rounded(z):
        z = np.asarray(z, float)
        r = r_of_z(z)
        low = z < c
        r[low] += -c + np.sqrt(np.clip(c * c - (c - z[low]) ** 2, 0.0, None))
        return r

    return rounded


def _resample(pts: np.ndarray, ds_max: float, dtheta_max: float = np.radians(10.0)) -> np.ndarray:
    """Resample a polyline so segments are <= ds_max long and turn <= ~dtheta_max; keeps endpoints."""
    d = np.diff(pts, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = np.concatenate([[True], seg > 0])
    pts, d, seg = pts[keep], d[seg > 0], seg[seg > 0]
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi)
    cost = seg / ds_max
    cost[:-1] += 0.5 * turn / dtheta_max  # share each vertex's turn between its two segments
    cost[1:] += 0.5 * turn / dtheta_max
    cum = np.concatenate([[0.0], np.cumsum(cost)])
    u = np.linspace(0.0, cum[-1], max(1, int(np.ceil(cum[-1]))) + 1)
    out = np.stack([np.interp(u, cum, pts[:, 0]), np.interp(u, cum, pts[:, 1])], axis=1)
    out[0], out[-1] = pts[0], pts[-1]  # exact endpoints (z = 0 and z = height stay exact)
    return out


def _erode(r_of_z, height: float, wall: float, z: np.ndarray) -> np.ndarray:
    """Max inner radius at each z such that a disc of radius `wall` fits inside r <= r_out(z).

    The outer curve is extended vertically above the rim so the open top does not erode.
    """
    step = min(wall / 4.0, 5e-4)
    zz = np.linspace(0.0, height + wall, int(np.ceil((height + wall) / 1e-4)) + 1)
    dense = np.stack([r_of_z(np.minimum(zz, height)), zz], axis=1)
    b = _resample(dense, step, np.inf)  # arc-length samples also cover near-horizontal parts
    out = np.empty_like(z)
    for lo in range(0, len(z), 512):  # chunked to bound memory
        dz = b[None, :, 1] - z[lo : lo + 512, None]
        val = b[None, :, 0] - np.sqrt(np.clip(wall * wall - dz * dz, 0.0, None))
        out[lo : lo + 512] = np.where(np.abs(dz) < wall, val, np.inf).min(axis=1)
    return out


# ---------------------------------------------------------------------------------------------
# kind profiles: each returns r(z) plus the numbers the builder and decorations need


def _neck_lip(rng, height):
    """Height and radial size of the small bead at the top of a neck."""
    lip_h = min(0.012, 0.06 * height)
    return lip_h, float(rng.uniform(0.4e-3, 1.5e-3))


def _bottle(rng, h):
    R = h * rng.uniform(0.14, 0.21)
    rn = float(np.clip(R * rng.uniform(0.28, 0.45), 0.006, 0.8 * R))
    z_sh, l_sh = h * rng.uniform(0.48, 0.65), h * rng.uniform(0.1, 0.2)
    lip_h, lip = _neck_lip(rng, h)
    taper = rng.uniform(0.96, 1.0)
    c = R * rng.uniform(0.1, 0.3)
    f = _knot_curve(
        [0, z_sh, z_sh + l_sh, h - lip_h, h - 0.4 * lip_h, h],
        [R, R * taper, rn, rn, rn + lip, rn + lip],
        ["lin", "cos", "lin", "cos", "lin"],
    )
    p = dict(body_radius=R, neck_radius=rn, shoulder_z=z_sh, shoulder_len=l_sh, lip=lip, corner=c)
    return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.02, 0.05), neck_len=h - z_sh - l_sh, params=p)


def _cup(rng, h):
    R = h * rng.uniform(0.33, 0.48)
    rb = R * rng.uniform(0.72, 0.95)
    c = min(0.3 * rb, rng.uniform(0.003, 0.01))
    f = _knot_curve([0, h], [rb, R], ["lin"])
    p = dict(rim_radius=R, bottom_radius=rb, corner=c)
    return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.04, 0.08), params=p)


def _wine_glass(rng, h):
    Rb = h * rng.uniform(0.2, 0.28)
    Rf = Rb * rng.uniform(0.8, 1.05)
    tf, d = rng.uniform(2.5e-3, 4.5e-3), rng.uniform(3e-3, 8e-3)  # foot disc and its slope
    rs = max(0.0025, h * rng.uniform(0.012, 0.02))
    z_b = tf + d + h * rng.uniform(0.25, 0.4)  # stem top = bowl bottom
    tm = rng.uniform(0.35, 0.6)  # where the bowl is widest (fraction of bowl height)
    r_rim = Rb * rng.uniform(0.75, 0.95)
    zm = z_b + tm * (h - z_b)
    f = _knot_curve([0, tf, tf + d, z_b, zm, h], [Rf, Rf, rs, rs, Rb, r_rim], ["lin", "cos", "lin", "ell", "cos"])
    c = min(0.45 * tf, 1.5e-3)
    p = dict(
        bowl_radius=Rb,
        rim_radius=r_rim,
        bowl_widest=tm,
        foot_radius=Rf,
        foot_thickness=tf,
        stem_radius=rs,
        stem_top=z_b,
    )
    # the stem is solid: the cavity floor sits above the stem top
    return dict(r=_round_bottom(f, c), base=tf, floor_z=z_b, base_h=tf + 0.5 * d, params=p)


def _beaker(rng, h):
    R = h * rng.uniform(0.28, 0.42)
    lh, lip = rng.uniform(2.5e-3, 4e-3), rng.uniform(0.8e-3, 2e-3)
    c = rng.uniform(2e-3, 5e-3)
    f = _knot_curve([0, h - lh, h], [R, R, R + lip], ["lin", "cos"])
    p = dict(radius=R, lip=lip, lip_height=lh, corner=c)
    return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.015, 0.03), params=p)


def _flask(rng, h):
    lip_h, lip = _neck_lip(rng, h)
    if rng.random() < 0.5:  # Erlenmeyer: cone into a cylindrical neck
        Rb = h * rng.uniform(0.3, 0.4)
        rn = max(Rb * rng.uniform(0.18, 0.28), 0.008)
        z_n = h * rng.uniform(0.6, 0.72)
        c = rng.uniform(2e-3, 5e-3)
        f = _knot_curve(
            [0, z_n, h - lip_h, h - 0.4 * lip_h, h], [Rb, rn, rn, rn + lip, rn + lip], ["lin", "lin", "cos", "lin"]
        )
        p = dict(style="conical", base_radius=Rb, neck_radius=rn, neck_z=z_n, lip=lip, corner=c)
        return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.02, 0.04), neck_len=h - z_n, params=p)
    # round-bottom flask cut flat at z = 0 so it stands
    Rs = h * rng.uniform(0.28, 0.34)
    rb = Rs * rng.uniform(0.4, 0.6)
    zc = np.sqrt(Rs * Rs - rb * rb)
    rn = max(Rs * rng.uniform(0.2, 0.3), 0.008)
    z_j = zc + np.sqrt(Rs * Rs - rn * rn)
    neck = _knot_curve([0, h - lip_h, h - 0.4 * lip_h, h], [rn, rn, rn + lip, rn + lip], ["lin", "cos", "lin"])

    def f(z):
        z = np.asarray(z, float)
        sphere = np.sqrt(np.clip(Rs * Rs - (z - zc) ** 2, 0.0, None))
        return np.where(z < z_j, np.maximum(sphere, rn), neck(z))

    p = dict(style="round", sphere_radius=Rs, flat_radius=rb, neck_radius=rn, lip=lip)
    return dict(r=f, base=h * rng.uniform(0.02, 0.04), neck_len=h - z_j, params=p)


def _bowl(rng, h):
    R = h * rng.uniform(1.0, 1.5)
    rb = R * rng.uniform(0.35, 0.55)
    m = rng.uniform(0.1, 0.5)  # mix of round (ell) and conical (lin) wall

    def f(z):
        t = np.clip(np.asarray(z, float) / h, 0.0, 1.0)
        return rb + (R - rb) * ((1 - m) * _ease(t, "ell") + m * t)

    p = dict(rim_radius=R, bottom_radius=rb, conical_mix=m)
    return dict(r=f, base=h * rng.uniform(0.06, 0.1), params=p)


def _vase(rng, h):
    R = h * rng.uniform(0.18, 0.27)
    rb = R * rng.uniform(0.55, 0.8)
    rn = max(R * rng.uniform(0.35, 0.6), 0.008)
    rr = rn * rng.uniform(1.15, 1.5)
    z1, z2 = h * rng.uniform(0.25, 0.45), h * rng.uniform(0.7, 0.85)
    c = min(0.3 * rb, rng.uniform(2e-3, 6e-3))
    f = _knot_curve([0, z1, z2, h], [rb, R, rn, rr], ["cos", "cos", "cos"])
    p = dict(base_radius=rb, belly_radius=R, belly_z=z1, neck_radius=rn, neck_z=z2, rim_radius=rr, corner=c)
    return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.03, 0.06), params=p)


def _jar(rng, h):
    R = h * rng.uniform(0.3, 0.42)
    rn = R * rng.uniform(0.75, 0.88)
    z_sh, l_sh = h * rng.uniform(0.72, 0.82), h * rng.uniform(0.04, 0.08)
    c = R * rng.uniform(0.05, 0.15)
    f = _knot_curve([0, z_sh, z_sh + l_sh, h], [R, R, rn, rn], ["lin", "cos", "lin"])
    p = dict(body_radius=R, neck_radius=rn, shoulder_z=z_sh, shoulder_len=l_sh, corner=c)
    return dict(r=_round_bottom(f, c), base=h * rng.uniform(0.03, 0.05), neck_len=h - z_sh - l_sh, params=p)


_PROFILES = {
    "bottle": _bottle,
    "cup": _cup,
    "wine_glass": _wine_glass,
    "beaker": _beaker,
    "flask": _flask,
    "bowl": _bowl,
    "vase": _vase,
    "jar": _jar,
}


# ---------------------------------------------------------------------------------------------
# revolve


def revolve(profile: np.ndarray, segments: int):
    """Revolve a closed (r, z) loop that starts and ends on the axis (r == 0) and runs
    counter-clockwise (material on the left). Points with r == 0 become single pole vertices,
    so there are no degenerate triangles. Returns vertices, faces, face segment index, face
    azimuth index."""
    ang = 2 * np.pi * np.arange(segments) / segments
    ca, sa = np.cos(ang), np.sin(ang)
    rings, verts, n = [], [], 0
    for r, z in profile:
        if r == 0:
            rings.append(np.full(segments, n))
            verts.append([[0.0, 0.0, z]])
            n += 1
        else:
            rings.append(n + np.arange(segments))
            verts.append(np.stack([r * ca, r * sa, np.full(segments, z)], axis=1))
            n += segments
    k = np.arange(segments)
    faces, fseg, fk = [], [], []
    for i in range(len(profile) - 1):
        a, b = rings[i], rings[i + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        if profile[i, 0] != 0:  # triangle (a_k, a_k+1, b_k); vanishes when a is a pole
            faces.append(np.stack([a, a1, b], axis=1))
            fseg.append(np.full(segments, i))
            fk.append(k)
        if profile[i + 1, 0] != 0:  # triangle (a_k+1, b_k+1, b_k); vanishes when b is a pole
            faces.append(np.stack([a1, b1, b], axis=1))
            fseg.append(np.full(segments, i))
            fk.append(k)
    return (
        np.concatenate(verts).astype(np.float64),
        np.concatenate(faces).astype(np.int64),
        np.concatenate(fseg),
        np.concatenate(fk),
    )


# ---------------------------------------------------------------------------------------------
# body construction


def _body_profile(prof: dict, height: float, wall: float):
    """Closed (r, z) loop, per-point labels and the clamped wall / floor for one kind."""
    r_of_z = prof["r"]
    ds = min(0.01, height / 25.0)  # ring spacing: <= 1 cm so label bands always contain rings
    zg = np.linspace(0.0, height, int(np.ceil(height / 1e-4)) + 1)
    outer = _resample(np.stack([r_of_z(zg), zg], axis=1), ds)
    floor_z = max(prof.get("floor_z", 0.0), prof["base"], 1.5 * wall)
    # clamp the wall so narrow necks / rims keep an open cavity
    upper = zg >= floor_z + 0.5 * (height - floor_z)
    wall = float(np.clip(wall, _MIN_WALL, 0.3 * r_of_z(zg[upper]).min()))
    floor_z = max(floor_z, 1.5 * wall)
    zi = np.linspace(floor_z, height, int(np.ceil((height - floor_z) / min(wall / 4, 5e-4))) + 1)
    ri = _erode(r_of_z, height, wall, zi)
    r_min = max(0.5 * wall, 1e-3)  # smallest floor disc: keeps the floor fan well-shaped
    bad = np.nonzero(ri < r_min)[0]
    j0 = bad[-1] + 1 if len(bad) else 0  # cavity = the contiguous open run below the rim
    inner = _resample(np.stack([ri[j0:], zi[j0:]], axis=1)[::-1], ds)
    z_lo = float(zi[j0])
    loop = np.concatenate([[[0.0, 0.0]], outer, inner, [[0.0, z_lo]]])
    labels = np.concatenate([[_AXIS_BOTTOM], np.full(len(outer), _OUTER), np.full(len(inner), _INNER), [_AXIS_TOP]])
    return loop, labels, wall, z_lo


def _segment_regions(labels: np.ndarray) -> np.ndarray:
    a, b = labels[:-1], labels[1:]
    reg = np.full(len(a), REGION_OUTER)
    reg[a == _AXIS_BOTTOM] = REGION_BOTTOM
    reg[(a == _OUTER) & (b == _INNER)] = REGION_RIM
    reg[(a == _INNER) & (b == _INNER)] = REGION_INNER
    reg[b == _AXIS_TOP] = REGION_FLOOR
    return reg


def _cap_mesh(rng, prof, r_of_z, height, wall, segments):
    """Screw-cap-like closed shell: a disc on the rim with a skirt hugging the neck outside."""
    skirt = float(prof["neck_len"] * rng.uniform(0.35, 0.7))
    zs = np.linspace(height - skirt, height, 200)
    rn = float(r_of_z(zs).max()) + _CAP_GAP  # clear the widest point (lip) under the skirt
    t = max(1.2e-3, 1.5 * wall) * rng.uniform(1.0, 1.6)
    top = float(rng.uniform(1.5e-3, 4e-3))
    z0, z1 = height + _CAP_GAP, height + _CAP_GAP + top
    loop = np.array([[0, z0], [rn, z0], [rn, height - skirt], [rn + t, height - skirt], [rn + t, z1], [0, z1]], float)
    v, f, _, _ = revolve(loop, segments)
    return v, f, dict(skirt=skirt, inner_radius=rn, thickness=t, top_thickness=top)


# ---------------------------------------------------------------------------------------------
# decorations (tag existing faces)


def _label_mask(rng, zc, fk, outer, height, segments):
    z1 = height * rng.uniform(0.1, 0.5)
    z2 = min(z1 + height * rng.uniform(0.15, 0.4), 0.92 * height)
    full = bool(rng.random() < 0.4)
    start, span = float(rng.uniform(0, 2 * np.pi)), float(rng.uniform(np.pi / 3, 5 * np.pi / 3))
    theta = (fk + 0.5) * 2 * np.pi / segments
    in_span = full | (((theta - start) % (2 * np.pi)) < span)
    mask = outer & (zc >= z1) & (zc <= z2) & in_span
    info = dict(z_min=z1, z_max=z2, full_wrap=full, azimuth_start=start, azimuth_span=2 * np.pi if full else span)
    return mask, info


def _block_mask(rng, s, theta, radius, outer, height):
    """Irregular blobs on the outer wall: a star-shaped region with a random-harmonic boundary
    in local (azimuthal arc, profile arc length) surface coordinates."""
    mask, blobs = np.zeros(len(s), bool), []
    idx = np.nonzero(outer)[0]
    for _ in range(int(rng.integers(1, 4))):
        c = idx[rng.integers(len(idx))]
        size = height * rng.uniform(0.06, 0.18)
        amp = rng.uniform(0.0, 0.35, 5) / np.arange(1, 6)
        ph = rng.uniform(0, 2 * np.pi, 5)
        dx = ((theta - theta[c] + np.pi) % (2 * np.pi) - np.pi) * radius[c]
        dy = s - s[c]
        phi = np.arctan2(dy, dx)
        edge = size * np.maximum(0.3, 1 + (amp[None] * np.cos(np.arange(1, 6)[None] * phi[:, None] + ph[None])).sum(1))
        mask |= outer & (np.hypot(dx, dy) < edge)
        blobs.append(dict(s=float(s[c]), azimuth=float(theta[c]), size=float(size)))
    return mask, blobs


def _to_json(x):
    if isinstance(x, dict):
        return {k: _to_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_json(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x


def make_vessel(
    kind: str,
    rng: np.random.Generator,
    height: float,
    wall_thickness: float,
    decorations: dict[str, float] | None = None,
    segments: int = 64,
) -> Vessel:
    """Sample one vessel of `kind`; `decorations` maps OPAQUE_PARTS names to probabilities."""
    if kind not in _PROFILES:
        raise ValueError(f"unknown vessel kind {kind!r}; expected one of {VESSEL_KINDS}")
    unknown = set(decorations or {}) - set(OPAQUE_PARTS)
    if unknown:
        raise ValueError(f"unknown decorations {sorted(unknown)}; expected {OPAQUE_PARTS}")
    height = float(height)
    prof = _PROFILES[kind](rng, height)
    loop, labels, wall, z_lo = _body_profile(prof, height, float(wall_thickness))
    cavity = _cavity(loop[labels == _INNER], segments)
    v, f, fseg, fk = revolve(loop, segments)
    region = _segment_regions(labels)[fseg]
    zc = v[f, 2].mean(axis=1)
    outer = region == REGION_OUTER

    # arc length along the outer profile at each face's segment midpoint (block coordinates)
    seg_len = np.hypot(*np.diff(loop, axis=0).T)
    seg_s = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1] + 0.5 * seg_len
    seg_r = 0.5 * (loop[:-1, 0] + loop[1:, 0])
    theta = (fk + 0.5) * 2 * np.pi / segments

    tag = np.zeros(len(f), np.uint8)  # index into OPAQUE_PARTS + 1 (0 = body)
    deco, extra_v, extra_f = {}, [], []
    for i, name in enumerate(OPAQUE_PARTS, start=1):
        p = float((decorations or {}).get(name, 0.0))
        if not (p > 0 and rng.random() < p):
            continue
        if name == "cap":
            if kind not in CAP_KINDS:
                continue
            cv, cf, deco["cap"] = _cap_mesh(rng, prof, prof["r"], height, wall, segments)
            extra_v.append(cv)
            extra_f.append(cf)
        elif name == "label":
            m, deco["label"] = _label_mask(rng, zc, fk, outer, height, segments)
            tag[m] = i
        elif name == "base":
            base_h = prof.get("base_h", height * rng.uniform(0.03, 0.1))
            tag[(region == REGION_BOTTOM) | (outer & (zc < base_h))] = i
            deco["base"] = dict(height=base_h)
        else:
            m, deco["block"] = _block_mask(rng, seg_s[fseg], theta, seg_r[fseg], outer, height)
            tag[m] = i

    if extra_v:  # cap shell appended after the body faces
        cv, cf = extra_v[0], extra_f[0]
        f = np.concatenate([f, cf + len(v)])
        v = np.concatenate([v, cv])
        tag = np.concatenate([tag, np.full(len(cf), OPAQUE_PARTS.index("cap") + 1, np.uint8)])

    present = [0] + [i for i in range(1, len(OPAQUE_PARTS) + 1) if np.any(tag == i)]
    parts = ["body"] + [OPAQUE_PARTS[i - 1] for i in present[1:]]
    remap = np.zeros(len(OPAQUE_PARTS) + 1, np.uint8)
    remap[present] = np.arange(len(present), dtype=np.uint8)
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    params = dict(
        kind=kind,
        height=height,
        radius=float(loop[:, 0].max()),
        wall=wall,
        floor_z=z_lo,
        segments=int(segments),
        profile=prof["params"],
        decorations=deco,
    )
    return Vessel(mesh=mesh, face_part=remap[tag], parts=parts, params=_to_json(params), cavity=cavity)


def _cavity(inner: np.ndarray, segments: int) -> trimesh.Trimesh:
    """The closed solid inside the inner wall (rim down to floor in `inner`), shrunk by CAVITY_GAP:
    floor -> up the inner wall -> across the rim plane, revolved like the body."""
    rising = inner[::-1].copy()  # floor to rim
    rising[:, 0] = np.maximum(rising[:, 0] - CAVITY_GAP, CAVITY_GAP)
    rising[0, 1] += CAVITY_GAP
    loop = np.concatenate([[[0.0, rising[0, 1]]], rising, [[0.0, rising[-1, 1]]]])
    v, f, _, _ = revolve(loop, segments)
    return trimesh.Trimesh(vertices=v, faces=f, process=False)
