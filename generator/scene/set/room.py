"""The set around the objects (recipe `room`, `lights`): a room of floor and four walls (one with a
window, optionally a shelf with books) around a table on legs, and area / spot lights aimed at the
table. World frame as everywhere: the table top at z = 0, so the floor lies at -table_height.

Everything is drawn from the scene's SET stream, so turning the room or the lights on leaves the
objects, poses, cameras and HDR of a scene as they were.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from generator.recipe import ROOM_MARGIN, Lights, Recipe
from generator.rng import uniform
from generator.scene.description import Light, Material
from generator.scene.set import surfaces

WALL_THICKNESS = 0.1
FLOOR_THICKNESS = 0.05
LEG_SECTION = 0.05  # square table legs (m)
LEG_INSET = 0.06  # from the top's edges


@dataclass
class RoomBuild:
    mesh: trimesh.Trimesh  # world frame
    face_part: np.ndarray
    parts: list[str]
    materials: list[Material]
    record: dict  # meta.json scene.room


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo).apply_translation((lo + hi) / 2)


def table_legs(side: float, top_thickness: float, height: float) -> trimesh.Trimesh:
    """Four square legs under a square top of `side` (top face at z = 0), down to the floor."""
    c = side / 2 - LEG_INSET - LEG_SECTION / 2
    legs = [
        _box(
            [x - LEG_SECTION / 2, y - LEG_SECTION / 2, -height],
            [x + LEG_SECTION / 2, y + LEG_SECTION / 2, -top_thickness],
        )
        for x in (-c, c)
        for y in (-c, c)
    ]
    return trimesh.util.concatenate(legs)


def sample_room(recipe: Recipe, rng: np.random.Generator, store) -> RoomBuild:
    """Floor, walls (a window in one), maybe a shelf with books; the room's centre is offset from the
    table as far as keeps every camera ROOM_MARGIN inside the walls."""
    r = recipe.room
    size = np.array([uniform(rng, r.size), uniform(rng, r.size)])
    wall_height, table_height = uniform(rng, r.wall_height), uniform(rng, r.table_height)
    reach = recipe.camera.distance[1] + ROOM_MARGIN
    centre = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1)]) * np.maximum(size / 2 - reach, 0.0)
    floor_z, top_z = -table_height, -table_height + wall_height
    lo, hi = centre - size / 2, centre + size / 2
    pieces = {"floor": [_box([*lo, floor_z - FLOOR_THICKNESS], [*hi, floor_z])], "wall": [], "shelf": [], "books": []}
    t = WALL_THICKNESS
    # walls as (axis along the wall, fixed coordinate, start, end): south, north (along x), west, east (along y)
    walls = [(0, lo[1] - t / 2, lo[0] - t, hi[0] + t), (0, hi[1] + t / 2, lo[0] - t, hi[0] + t)]
    walls += [(1, lo[0] - t / 2, lo[1], hi[1]), (1, hi[0] + t / 2, lo[1], hi[1])]
    window_wall = int(rng.integers(4)) if rng.uniform() < r.window_probability else None
    window = None
    for k, (axis, at, start, end) in enumerate(walls):
        if k == window_wall:
            window = _window(rng, start, end, wall_height)
            pieces["wall"] += _wall_with_hole(axis, at, start, end, floor_z, top_z, window)
        else:
            pieces["wall"].append(_wall(axis, at, start, end, floor_z, top_z))
    shelf = None
    if rng.uniform() < r.shelf_probability:
        choices = [k for k in range(4) if k != window_wall]
        shelf = _shelf(rng, walls[choices[int(rng.integers(len(choices)))]], lo, hi, floor_z, wall_height)
        pieces["shelf"].append(shelf.pop("plank"))
        pieces["books"] += shelf.pop("books")
    parts = [name for name in ("floor", "wall", "shelf", "books") if pieces[name]]
    meshes, face_part = [], []
    for index, name in enumerate(parts):
        for mesh in pieces[name]:
            meshes.append(mesh)
            face_part.append(np.full(len(mesh.faces), index, np.uint8))
    materials = [_material(name, rng, recipe, store) for name in parts]
    record = {
        "size": [round(float(x), 6) for x in size],
        "centre": [round(float(x), 6) for x in centre],
        "wall_height": round(wall_height, 6),
        "table_height": round(table_height, 6),
        "window": window and {k: round(v, 6) if isinstance(v, float) else v for k, v in window.items()},
        "shelf": shelf,
        "families": {name: m.material_class for name, m in zip(parts, materials, strict=True)},
    }
    if window is not None:
        record["window"]["wall"] = ("south", "north", "west", "east")[window_wall]
    return RoomBuild(trimesh.util.concatenate(meshes), np.concatenate(face_part), parts, materials, record)


def _material(part: str, rng, recipe: Recipe, store) -> Material:
    if part == "books":  # cloth and paper covers: plain colours, no library family
        material = surfaces.sample_surface(
            rng, "shelf", recipe.surfaces.model_copy(update={"families": ["laminate"], "pbr_folders": []}), store
        )
        return material.model_copy(update={"name": "books", "roughness": 0.7})
    return surfaces.sample_surface(rng, "shelf" if part == "shelf" else part, recipe.surfaces, store)


def _wall(axis: int, at: float, start: float, end: float, z0: float, z1: float) -> trimesh.Trimesh:
    t = WALL_THICKNESS / 2
    if axis == 0:
        return _box([start, at - t, z0], [end, at + t, z1])
    return _box([at - t, start, z0], [at + t, end, z1])


def _window(rng, start: float, end: float, wall_height: float) -> dict:
    length = end - start
    width = float(rng.uniform(0.8, max(0.81, min(1.8, length - 0.8))))
    sill = float(rng.uniform(0.75, 1.0))
    height = float(rng.uniform(0.9, max(0.91, min(1.5, wall_height - sill - 0.2))))
    middle = float(rng.uniform(start + 0.4 + width / 2, end - 0.4 - width / 2))
    return {"from": middle - width / 2, "to": middle + width / 2, "sill": sill, "height": height}


def _wall_with_hole(axis, at, start, end, z0, z1, window) -> list[trimesh.Trimesh]:
    """A wall as four boxes around its window opening (the HDR shows through)."""
    a, b = window["from"], window["to"]
    s0, s1 = z0 + window["sill"], z0 + window["sill"] + window["height"]
    return [
        _wall(axis, at, start, a, z0, z1),
        _wall(axis, at, b, end, z0, z1),
        _wall(axis, at, a, b, z0, s0),
        _wall(axis, at, a, b, s1, z1),
    ]


def _shelf(rng, wall, lo, hi, floor_z: float, wall_height: float) -> dict:
    """A plank on the inside of `wall` and a row of books standing on it."""
    axis, at, start, end = wall
    inward = 1.0 if at < (lo[1 - axis] + hi[1 - axis]) / 2 else -1.0
    face = at + inward * WALL_THICKNESS / 2
    length = float(rng.uniform(0.8, min(1.6, end - start - 0.4)))
    begin = float(rng.uniform(start + 0.2, end - 0.2 - length))
    depth, height = float(rng.uniform(0.22, 0.3)), float(rng.uniform(1.0, min(1.6, wall_height - 0.5)))
    z = floor_z + height

    def box(u0, u1, v0, v1, z0, z1):  # u along the wall, v away from it
        p, q = sorted((face + inward * v0, face + inward * v1))
        return _box([u0, p, z0], [u1, q, z1]) if axis == 0 else _box([p, u0, z0], [q, u1, z1])

    plank = box(begin, begin + length, 0.0, depth, z - 0.03, z)
    books, u = [], begin + float(rng.uniform(0.02, 0.2))
    while True:
        width = float(rng.uniform(0.02, 0.06))
        if u + width > begin + length - 0.02:
            break
        book_depth, book_height = float(rng.uniform(0.14, min(0.22, depth))), float(rng.uniform(0.15, 0.3))
        books.append(box(u, u + width, 0.01, 0.01 + book_depth, z, z + book_height))
        u += width + float(rng.uniform(0.0, 0.01))
    return {
        "plank": plank,
        "books": books,
        "height": round(height, 6),
        "length": round(length, 6),
        "book_count": len(books),
    }


def sample_lights(settings: Lights, rng: np.random.Generator, room: dict | None) -> list[Light]:
    """Area / spot lights around the table centre, aimed at it (a little off), inside the room."""
    lights = []
    for _ in range(int(rng.integers(settings.count[0], settings.count[1] + 1))):
        kind = settings.kinds[int(rng.integers(len(settings.kinds)))]
        distance, elevation = uniform(rng, settings.distance), np.radians(uniform(rng, settings.elevation_deg))
        azimuth = rng.uniform(0, 2 * np.pi)
        position = distance * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
        )
        if room is not None:  # inside the walls, below their top
            half, centre = np.asarray(room["size"]) / 2 - 0.2, np.asarray(room["centre"])
            position[:2] = np.clip(position[:2], centre - half, centre + half)
            position[2] = min(position[2], room["wall_height"] - room["table_height"] - 0.1)
        target = np.append(rng.normal(0, 0.1, 2), 0.0)
        temperature = uniform(rng, settings.temperature_k)
        lights.append(
            Light(
                kind=kind,
                position=[round(float(x), 6) for x in position],
                target=[round(float(x), 6) for x in target],
                power_w=uniform(rng, settings.power_w),
                size=uniform(rng, settings.size),
                spot_angle_deg=uniform(rng, settings.spot_angle_deg),
                color=blackbody(temperature),
                temperature_k=temperature,
            )
        )
    return lights


def blackbody(kelvin: float) -> list[float]:
    """Linear RGB (max channel 1) of a black body, from Tanner Helland's fit of the CIE colour
    matching (sRGB primaries), good to a few percent from 1000 K to 40000 K."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = surfaces.srgb_to_linear(np.clip([r, g, b], 0, 255) / 255.0)
    return [round(float(x), 6) for x in rgb / rgb.max()]
