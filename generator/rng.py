"""Seeded random streams: every random choice flows from (recipe seed, indices, stream)."""

import numpy as np

# Stream ids keep independent choices independent: changing the camera sampling never
# shifts the scene sampling of the same index.
SCENE, VIEW, RENDER, WATER = 0, 1, 2, 3


def rng_for(seed: int, *keys: int) -> np.random.Generator:
    """A generator that depends only on its arguments (never on global state or call order)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *map(int, keys)])))


def render_seed(seed: int, index: int) -> int:
    """The Cycles noise seed of one sample (same for both images of the pair)."""
    return int(rng_for(seed, index, RENDER).integers(0, 2**31 - 1))
