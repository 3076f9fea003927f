"""Inpainting augmentation (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.4),
the pure part: the two steps and the hook."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_recipe

from generator.labels import inpaint
from generator.recipe import RecipeError


def flat_grey(image, mask):
    """A user hook as a diffusion inpainter would be plugged in: fill the hole with grey."""
    out = image.copy()
    out[mask] = 128
    return out


def _scene():
    """A 40x40 image: table (id 3) striped, plate (id 2) checkered, object (id 1) solid red."""
    ids = np.full((40, 40), 3, np.uint16)
    ids[8:32, 8:32] = 2
    ids[16:24, 16:24] = 1
    image = np.zeros((40, 40, 3), np.uint8)
    image[..., 1] = (np.arange(40) % 2 * 60 + 90)[None, :]  # table stripes
    plate = (np.indices((40, 40)).sum(0) // 2 % 2 * 255).astype(np.uint8)
    image[ids == 2] = plate[ids == 2, None]
    image[ids == 1] = [220, 20, 20]
    return image, ids


@pytest.mark.parametrize("name", ["telea", "ns", "test_inpaint:flat_grey"])
def test_two_step_augmentation_keeps_objects_and_removes_the_plate(name):
    image, ids = _scene()
    out = inpaint.augment(
        image, ids, remove_ids=[2], keep_ids=[1], inpainter=inpaint.load_inpainter(name, 3.0), grow_px=1, feather_px=0.0
    )
    np.testing.assert_array_equal(out[ids == 1], image[ids == 1])  # the object, untouched
    np.testing.assert_array_equal(out[0:6, 0:6], image[0:6, 0:6])  # the table far from the hole
    plate = ids == 2
    gray = lambda a: a[plate].astype(float).mean(-1)  # noqa: E731
    assert gray(out).std() < 0.2 * gray(image).std()  # the black/white checker is gone
    # step 1 filled the object's pixels too: no red leaks into the inpainted plate area
    assert out[plate][:, 0].mean() < 150
    if name.endswith("flat_grey"):
        np.testing.assert_array_equal(out[plate], 128)


def test_feathered_edges_blend_and_hooks_are_checked():
    image, ids = _scene()
    out = inpaint.augment(image, ids, [2], [1], inpaint.load_inpainter("telea", 3.0), feather_px=1.0)
    edge = out[16, 12:20, 0].astype(int)  # across the object's left edge: a ramp, not a step
    assert edge[0] < edge[3] < edge[-1]
    with pytest.raises(ValueError, match="no_such_module"):
        inpaint.load_inpainter("no_such_module:fn", 3.0)
    with pytest.raises(ValueError, match="not callable"):
        inpaint.load_inpainter("test_inpaint:__doc__", 3.0)
    with pytest.raises(ValueError, match="shape"):
        inpaint.augment(image, ids, [2], [1], lambda im, m: im[:10])


def test_a_hook_that_does_not_import_fails_before_any_render(tmp_path):
    from generator.run.pipeline import run

    recipe = tiny_recipe(
        markers={"enabled": True},
        outputs=["transparent", "mask_obj", "augmented"],
        augment={"inpainter": "not_installed.diffusion:inpaint"},
    )
    with pytest.raises(RecipeError) as err:
        run(recipe, tmp_path / "out")
    assert err.value.problems[0][0] == "augment.inpainter" and "not_installed" in str(err.value)
    assert not (tmp_path / "out").exists()
    with pytest.raises(RecipeError) as err:
        tiny_recipe(augment={"inpainter": "rm -rf /"})
    assert err.value.problems[0][0] == "augment.inpainter"
