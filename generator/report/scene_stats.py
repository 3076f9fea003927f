"""What the scenes of a dataset are made of (the report's "Scenes" section): placement modes and
containers, the room and its material families, lights, and the objects' poses (upright / lying /
leaning / inverted). Pure: reads meta.json dicts, one per sample; a scene seen from several views
counts once."""

from __future__ import annotations

from collections import Counter

import numpy as np

from generator.scene.description import CONTENTS, SCENERY

POSES = ("upright", "lying", "leaning", "inverted")


def tilt_deg(object_to_world) -> float:
    """Angle between the object's +Z axis (a vessel's axis) and world up."""
    z = np.asarray(object_to_world, float)[:3, 2]
    return float(np.degrees(np.arccos(np.clip(z[2] / np.linalg.norm(z), -1, 1))))


def pose_class(tilt: float, touches: bool | None = None) -> str:
    """upright (< 15 deg), inverted (> 165), lying (90 +- 15), else leaning; with `touches` given,
    a tilted object that touches nothing is "tilted" (resting on its own rim or edge)."""
    if tilt < 15:
        return "upright"
    if tilt > 165:
        return "inverted"
    if abs(tilt - 90) < 15:
        return "lying"
    return "tilted" if touches is False else "leaning"


def _scenes(metas: list[dict]) -> list[dict]:
    seen, out = set(), []
    for meta in metas:
        key = meta.get("scene_index", meta.get("key"))
        if key not in seen:
            seen.add(key)
            out.append(meta)
    return out


def _surfaces(meta: dict) -> dict[str, str]:
    """{surface: material class} of the table and the room's parts."""
    out = {}
    for obj in meta.get("objects", []):
        materials = obj.get("materials", [])
        if obj.get("category") == "table" and materials:
            out["table"] = materials[0].get("material_class", "")
        elif obj.get("category") == "room":
            parts = obj.get("parts", [])
            out.update({part: m.get("material_class", "") for part, m in zip(parts, materials, strict=True)})
    return out


def scene_stats(metas: list[dict]) -> dict:
    scenes = _scenes(metas)
    placement, containers, families, lights = Counter(), Counter(), {}, []
    poses, rooms, windows, shelves, liquids, pieces = Counter(), 0, 0, 0, Counter(), Counter()
    for meta in scenes:
        scene = meta.get("scene", {})
        record = scene.get("placement") or {"mode": "rest", "container": None}
        placement[record["mode"]] += 1
        if record.get("container"):
            containers[record["container"]] += 1
        room = scene.get("room")
        if room:
            rooms, windows, shelves = rooms + 1, windows + bool(room.get("window")), shelves + bool(room.get("shelf"))
        for surface, family in _surfaces(meta).items():
            families.setdefault(surface, Counter())[family] += 1
        lights.append(len(scene.get("lights", [])))
        for obj in meta.get("objects", []):
            if obj.get("category") == "liquid":
                liquids[_liquid_type(obj)] += 1
            elif obj.get("category") in CONTENTS:
                pieces[obj["category"]] += 1
            elif obj.get("category") not in SCENERY:
                poses[pose_class(tilt_deg(obj["object_to_world"]))] += 1
    n_objects = sum(poses.values())
    return {
        "scenes": len(scenes),
        "placement": dict(placement),
        "containers": dict(containers),
        "rooms": rooms,
        "windows": windows,
        "shelves": shelves,
        "families": {surface: dict(c.most_common()) for surface, c in families.items()},
        "lights_per_scene": float(np.mean(lights)) if lights else 0.0,
        "objects": n_objects,
        "poses": {p: poses[p] / n_objects if n_objects else 0.0 for p in POSES},
        "liquids": dict(liquids.most_common()),
        "pieces": dict(pieces.most_common()),
    }


def _liquid_type(obj: dict) -> str:
    """A liquid's type from its material's name (liquid_<type>; meta.json objects carry no source)."""
    name = (obj.get("materials") or [{}])[0].get("name", "")
    return name.removeprefix("liquid_") or "liquid"


def rows(stats: dict) -> list[dict]:
    """The stats as (what, value) rows for the report's table."""
    n = max(stats["scenes"], 1)

    def shares(counts: dict) -> str:
        return ", ".join(f"{k} {v / n:.0%}" for k, v in counts.items()) or "-"

    out = [
        {"what": "scenes (unique)", "value": stats["scenes"]},
        {"what": "placement", "value": shares(stats["placement"])},
        {"what": "containers", "value": shares(stats["containers"])},
        {
            "what": "room",
            "value": f"{stats['rooms'] / n:.0%} of scenes "
            f"(window {stats['windows'] / n:.0%}, shelf {stats['shelves'] / n:.0%})",
        },
        {"what": "lights per scene", "value": f"{stats['lights_per_scene']:.2f}"},
        {
            "what": f"object poses ({stats['objects']} objects)",
            "value": ", ".join(f"{p} {v:.0%}" for p, v in stats["poses"].items()),
        },
    ]
    out += [{"what": f"{surface} material", "value": shares(c)} for surface, c in stats["families"].items()]
    for what in ("liquids", "pieces"):  # pieces: the solid contents of the vessels
        if stats.get(what):
            per_scene = ", ".join(f"{k} {v / n:.2f}" for k, v in stats[what].items())
            out.append({"what": f"{what} per scene", "value": per_scene})
    return out
