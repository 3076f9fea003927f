"""The named random streams: distinct ids, and the water and sensor streams never collide."""

import numpy as np

from generator.labels.sensor_depth import sensor_rng
from generator.rng import Stream, render_seed, rng_for


def test_every_stream_id_is_distinct():
    ids = [int(s) for s in Stream]
    assert len(ids) == len(set(ids)), {s.name: int(s) for s in Stream}


def test_shipped_stream_ids_are_unchanged():
    # changing an id changes every dataset drawn from it; WATER has its own id, apart from SENSOR's
    assert {s.name: int(s) for s in Stream} == {
        "SCENE": 0,
        "VIEW": 1,
        "RENDER": 2,
        "SENSOR": 3,
        "WATER": 4,
        "IMAGING": 5,
        "PHYSICS": 6,
        "SET": 7,  # room, library surfaces, lights
        "CONTENT": 8,  # liquids
        "SOLIDS": 9,  # solid contents
        "PATTERN": 31,
    }


def test_water_and_sensor_draws_differ():
    # sample index == scene index when views_per_scene is 1: one shared id would make the two draws the same
    water = rng_for(7, 5, Stream.WATER).random(16)
    assert not np.array_equal(water, sensor_rng(7, 5).random(16))
    np.testing.assert_array_equal(sensor_rng(7, 5).random(16), rng_for(7, 5, Stream.SENSOR).random(16))


def test_streams_of_one_index_are_independent():
    draws = {s: rng_for(7, 5, s).random(8).tobytes() for s in Stream}
    assert len(set(draws.values())) == len(Stream)


def test_render_seed_is_the_render_stream():
    assert render_seed(7, 5) == int(rng_for(7, 5, Stream.RENDER).integers(0, 2**31 - 1))
