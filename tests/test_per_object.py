"""Per-object passes (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", Eq. 1-3):
each object rendered alone, composed back into the scene."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import decode

from generator.dataset.reader import read_samples
from generator.labels import per_object as compose


def test_compose_pure():
    a = np.array([[[0, 2.0], [1.0, 0]]], np.float32)
    b = np.array([[[3.0, 1.5], [0, 0]]], np.float32)
    D, M, S = compose.compose(np.concatenate([a, b]), [4, 7])
    np.testing.assert_array_equal(D, [[3.0, 1.5], [1.0, 0]])
    np.testing.assert_array_equal(M, [[True, True], [True, False]])
    np.testing.assert_array_equal(S, [[7, 7], [4, 0]])
    D, M, S = compose.compose(np.concatenate([a, b]), [4, 7], keep=[4])
    np.testing.assert_array_equal(S, [[0, 4], [4, 0]])


@pytest.fixture(scope="module")
def per_object(rendered_per_object):
    _, out, _ = rendered_per_object
    raw = list(read_samples(out))
    return [(decode(s), *compose.read_per_object(s)) for s in raw], raw


def test_composition_equals_the_full_scene(per_object):
    samples, raw = per_object
    checked_glass = 0
    for s, ids, depths in samples:
        meta = s["meta"]
        assert ids == [o["id"] for o in meta["objects"]] == meta["per_object"]["ids"]
        assert depths.shape == (len(ids),) + s["depth"].shape and depths.dtype == np.float32
        D, M, S = compose.compose(depths, ids)
        # away from silhouettes (the passes differ there only by pixel-filter jitter)
        from scipy.ndimage import binary_erosion

        interior = np.zeros_like(M)
        for i in np.unique(s["mask_obj"]):
            interior |= binary_erosion(s["mask_obj"] == i, iterations=1)
        agree = np.mean(S[interior] == s["mask_obj"][interior])
        assert agree > 0.995, agree
        same = interior & (S == s["mask_obj"]) & M
        rel = np.abs(D[same] - s["depth"][same]) / s["depth"][same]
        assert np.median(rel) < 1e-4 and np.percentile(rel, 99) < 1e-2
        np.testing.assert_array_equal(M[interior], (s["depth"] > 0)[interior])
        glass = same & (s["mask_tr"] == 1)  # transparent objects: the passes hold the first (glass) surface
        checked_glass += glass.sum()
        assert np.median(np.abs(D[glass] - s["depth"][glass]) / s["depth"][glass]) < 1e-4
        # amodal masks contain the visible ones
        masks = compose.amodal_masks(depths)
        for k, i in enumerate(ids):
            visible = s["mask_obj"] == i
            if np.any(visible & interior):
                assert np.mean(masks[k][visible & interior]) > 0.99
    assert checked_glass > 50


def test_mask_member_matches_depth(per_object):
    from generator.image_codecs import read_exr_bytes

    _, raw = per_object
    for r in raw:
        ids, depths = compose.read_per_object(r)
        m = read_exr_bytes(r["per_object_mask.exr"])
        for k, i in enumerate(ids):
            np.testing.assert_array_equal(m[str(i)] > 0.5, depths[k] > 0)
