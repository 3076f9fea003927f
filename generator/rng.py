"""Seeded random streams: every random choice flows from (recipe seed, indices, stream).

`Stream` is the one place where stream ids are named; tests/test_rng.py checks they are distinct.
"""

from enum import IntEnum

import numpy as np


class Stream(IntEnum):
    """The last key of `rng_for`: independent choices get independent streams, so changing the camera
    sampling never shifts the scene sampling of the same index. Changing an id changes datasets."""

    SCENE = 0  # rng_for(seed, scene_index, SCENE): objects, materials, table, lighting
    VIEW = 1  # rng_for(seed, scene_index, view_index, VIEW): the camera of one view
    RENDER = 2  # rng_for(seed, index, RENDER): the Cycles noise seed
    SENSOR = 3  # rng_for(seed, index, SENSOR): simulated raw sensor depth
    WATER = 4  # rng_for(seed, scene_index, WATER): water type, surface height, caustics (apart from SENSOR)
    IMAGING = 5  # rng_for(seed, index, IMAGING): exposure offset, white balance, vignetting, sensor noise
    PHYSICS = 6  # rng_for(seed, scene_index, PHYSICS): container, friction, drop orientations and spots
    SET = 7  # rng_for(seed, scene_index, SET): the room, library surfaces of table and room, lights
    CONTENT = 8  # rng_for(seed, scene_index, CONTENT): which vessels hold liquid, fill, liquid type
    SOLIDS = 9  # rng_for(seed, scene_index, SOLIDS): which vessels hold solid contents, their pieces, the drop
    PATTERN = 31  # rng_for(seed, PATTERN): the stereo projector's dot pattern (one per dataset)


def rng_for(seed: int, *keys: int) -> np.random.Generator:
    """A generator that depends only on its arguments (never on global state or call order)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *map(int, keys)])))


def render_seed(seed: int, index: int) -> int:
    """The Cycles noise seed of one sample (same for both images of the pair)."""
    return int(rng_for(seed, index, Stream.RENDER).integers(0, 2**31 - 1))


def pick_weighted(rng: np.random.Generator, choices: dict) -> str:
    """A name of `choices` (name -> an object with a `weight`), drawn by weight in name order."""
    names = sorted(choices)
    weights = np.array([choices[n].weight for n in names], float)
    return names[int(rng.choice(len(names), p=weights / weights.sum()))]


def uniform(rng: np.random.Generator, bounds) -> float:
    """A float drawn uniformly from a recipe range [lo, hi]; a fixed range [v, v] gives v and draws nothing."""
    lo, hi = bounds
    return float(rng.uniform(lo, hi)) if lo < hi else float(lo)
