"""Training triplets (crop / paste-back) and mask augmentation, on the synthetic dataset and (render tier)
on real Cycles renders."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from generator.train import mask_noise as maskaug
from generator.train import triplets
from generator.train.mask_noise import MaskAugmentation, augment_mask


def _box_mask(h, w, x0, y0, x1, y1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_crop_window_convention():
    # 20 x 10 box, margin 0.1 -> side 20 + 2*2 = 24, centred: left = (10+30-24)//2 = 8, top = (40+50-24)//2 = 33
    t = triplets.crop_window(_box_mask(100, 120, 10, 40, 30, 50), size=64, margin=0.1)
    assert (t.left, t.top, t.side, t.bbox) == (8, 33, 24, (10, 40, 30, 50))
    # at the image border the square is shifted inside the image and still contains the box
    t = triplets.crop_window(_box_mask(100, 120, 0, 90, 20, 100), size=64, margin=0.25)
    assert (t.left, t.top, t.side) == (0, 70, 30)
    # larger than the image along an axis: centred on the box, zero-padded
    t = triplets.crop_window(_box_mask(20, 120, 50, 0, 90, 20), size=32, margin=0.0)
    assert (t.left, t.top, t.side) == (50, -10, 40)
    crop = triplets.apply(np.full((20, 120), 7, np.uint8), t, nearest=True)
    assert crop.shape == (32, 32) and (crop[:8] == 0).all() and (crop[8:24] == 7).all() and (crop[24:] == 0).all()


@pytest.mark.parametrize("size", [97, 23])  # enlarging and shrinking
def test_round_trip_is_exact_on_a_linear_ramp(size):
    """Geometry check: bilinear / area resampling reproduce an affine image, so any half-pixel slip shows."""
    h, w = 60, 80
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = np.stack([3 * xx + 1, 2 * yy + 5, xx + yy], -1)
    t = triplets.crop_window(_box_mask(h, w, 20, 15, 61, 45), size=size, margin=0.1)
    crop = triplets.apply(ramp, t)
    # crop pixel (u, v) samples x = left + (u + 0.5) * S / size - 0.5
    u = np.arange(size)
    x = t.left + (u + 0.5) * t.side / size - 0.5
    inside = (x >= t.left) & (x <= t.left + t.side - 1)  # beyond the outer pixel centres cv2 clamps
    # bilinear enlargement is exact on a ramp; cv2's INTER_AREA box weights shift by < 0.03 px (slope 3)
    atol = 2e-3 if size > t.side else 0.1
    np.testing.assert_allclose(crop[size // 2, inside, 0], (3 * x + 1)[inside], atol=atol)
    box = _box_mask(h, w, *t.bbox)
    back = triplets.paste_back(crop, t, np.zeros_like(ramp), mask=box)
    inner = maskaug.erode(box, 1)  # border pixels extrapolate by clamping
    np.testing.assert_allclose(back[inner], ramp[inner], atol=2e-2 if size > t.side else 0.2)
    assert (back[~box] == 0).all()
    # the crop's intrinsics map a full-image pixel to the same crop position
    K = np.array([[100.0, 0, 39.5], [0, 100.0, 29.5], [0, 0, 1]])
    Kc = t.intrinsics(K)
    p = np.array([33.0, 22.0, 1.0])
    q = Kc @ np.linalg.inv(K) @ p
    assert q[0] == pytest.approx((33.0 + 0.5 - t.left) * size / t.side - 0.5)


def test_triplets_on_renders(tiny_dataset):
    _, _, samples = tiny_dataset
    count = 0
    for s in samples:
        expected = [
            o["id"]
            for o in s["meta"]["objects"]
            if o["transparent"] and o["visible_pixels"] > 0 and ((s["mask_obj"] == o["id"]) & (s["mask_tr"] > 0)).any()
        ]
        ts = triplets.sample_triplets(s, size=128, margin=0.1)
        assert [t.object_id for t in ts] == expected
        for t in ts:
            count += 1
            m_obj = s["mask_obj"] == t.object_id
            m_tr = (s["mask_tr"] > 0) & m_obj
            assert t.masked_input.shape == t.target.shape == (128, 128, 3) and t.masked_input.dtype == np.uint8
            assert t.mask.shape == (128, 128) and set(np.unique(t.mask)) <= {0, 1}
            # the window contains BBox(M_obj) and the object's pixels all land in the crop
            x0, y0, x1, y1 = triplets.bbox(m_obj)
            tr = t.transform
            assert tr.left <= x0 and tr.top <= y0 and x1 <= tr.left + tr.side and y1 <= tr.top + tr.side
            assert t.mask_obj.sum() == pytest.approx(m_obj.sum() * tr.scale**2, rel=0.25, abs=30)
            assert (t.mask <= t.mask_obj).all()  # M_tr is inside M_obj after the crop too
            # Ĩ_tr = I_tr ⊙ M_tr: nothing of the image survives away from M_tr
            import cv2

            # bilinear taps reach 1 px (8-neighbourhood), also into the zero padding outside the image
            near = cv2.dilate(triplets._window(m_tr.astype(np.uint8), tr), np.ones((3, 3), np.uint8))
            far = cv2.resize(near, (128, 128), interpolation=cv2.INTER_NEAREST_EXACT) == 0
            assert (t.masked_input[far] == 0).all()
            assert t.masked_input[t.mask > 0].mean() > 5
            # Ī_op is the opaque render (not the masked one): non-zero outside M_tr
            assert t.target[t.mask == 0].mean() > 5
    assert count >= 2


def test_crop_then_paste_reproduces_pixels(tiny_dataset):
    """T_B⁻¹(T_B(I)) == I inside B up to resampling error. Tolerance, per pixel: for an enlarging crop
    (scale s = size / S > 1), bilinear up then bilinear back mixes each pixel with its neighbours by at
    most 1/(4s) per axis, so |error| <= sum_8-neighbours |I_n - I| / (2 s) + 2 (two 8-bit roundings);
    on these images the mean error is also below 5 levels. Outside the paste mask nothing changes."""
    _, _, samples = tiny_dataset
    checked = 0
    for s in samples:
        img = s["transparent"].astype(float)
        h, w = img.shape[:2]
        pad = np.pad(img, ((1, 1), (1, 1), (0, 0)))  # zeros: a window reaching past the image pads with zeros
        neighbours = sum(
            np.abs(pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] - img) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
        )
        for t in triplets.sample_triplets(s, size=512, margin=0.1):
            tr = t.transform
            assert tr.scale > 1
            box = _box_mask(h, w, *tr.bbox)
            crop = triplets.apply(s["transparent"], tr)
            back = triplets.paste_back(crop, tr, np.zeros_like(s["transparent"]), mask=box)
            err = np.abs(back.astype(float) - img)
            bound = neighbours / (2 * tr.scale) + 2
            assert (err[box] <= bound[box]).all(), (t.key, t.object_id, float((err - bound)[box].max()))
            assert err[box].mean() < 5
            assert (back[~box] == 0).all()
            # the test can fail: a crop off by 3 output pixels breaks the tolerance
            shifted = triplets.paste_back(np.roll(crop, 3, axis=1), tr, np.zeros_like(s["transparent"]), mask=box)
            assert np.abs(shifted.astype(float) - img)[box].mean() > err[box].mean() + 1
            # OpacifyDepth's inference paste (§3.3): the edited masked crop goes back only inside M_tr
            full = s["opaque"].copy()
            out = triplets.paste_back(t.masked_input, tr, full)
            m_tr = tr.mask
            assert (out[~m_tr] == full[~m_tr]).all()
            inner = maskaug.erode(m_tr, 1)
            assert np.abs(out[inner].astype(float) - img[inner]).mean() < 8
            checked += 1
    assert checked >= 2


# --------------------------------------------------------------------------- mask augmentation


def _object_masks(dataset):
    _, _, samples = dataset
    out = []
    for s in samples:
        for o in s["meta"]["objects"]:
            m_obj = s["mask_obj"] == o["id"]
            m_tr = (s["mask_tr"] > 0) & m_obj
            if o["transparent"] and m_tr.sum() > 50:
                out.append((m_tr, m_obj))
    assert out
    return out


def test_mask_augmentation_model():
    assert MaskAugmentation().strength == 1.0
    with pytest.raises(ValidationError):
        MaskAugmentation(morph_px=-1)
    with pytest.raises(ValidationError):
        MaskAugmentation(bogus=1)
    assert MaskAugmentation(strength=0).is_identity()
    assert not MaskAugmentation().is_identity()


def test_strength_zero_is_identity(tiny_dataset):
    for m_tr, m_obj in _object_masks(tiny_dataset):
        for params in (
            MaskAugmentation(strength=0),
            MaskAugmentation(morph_px=0, elastic_px=0, holes=0, islands=0),
            MaskAugmentation(probability=0),
        ):
            out = augment_mask(m_tr, m_obj, params, np.random.default_rng(1))
            assert (out == m_tr).all()


def test_augmentation_is_seeded_and_bounded(tiny_dataset):
    params = MaskAugmentation(strength=1.0, morph_px=2, elastic_px=2, holes=3, islands=3, blob_px=2, contain_px=3)
    changed_any = False
    for m_tr, m_obj in _object_masks(tiny_dataset):
        a = augment_mask(m_tr, m_obj, params, np.random.default_rng(5))
        b = augment_mask(m_tr, m_obj, params, np.random.default_rng(5))
        c = augment_mask(m_tr, m_obj, params, np.random.default_rng(6))
        assert (a == b).all()
        changed_any |= bool((a != m_tr).any()) and bool((a != c).any())
        assert not (a & ~maskaug.dilate(m_obj, 3)).any()  # stays within dilate(M_obj, contain_px)
        # added pixels lie near the original mask: morph 2 + elastic 2 + island band 4 + island radius 2 (+1);
        # removed pixels (erosion, holes) are inside it by definition
        from scipy.ndimage import distance_transform_edt

        assert distance_transform_edt(~m_tr)[a & ~m_tr].max(initial=0) <= 2 + 2 + 4 + 2 + 1
        if m_tr.sum() > 1000:  # big masks keep their shape
            iou = (a & m_tr).sum() / max((a | m_tr).sum(), 1)
            assert iou > 0.6
    assert changed_any


@pytest.mark.parametrize("kind", ["morph", "elastic"])
def test_each_perturbation_is_bounded_by_its_amplitude(tiny_dataset, kind):
    from scipy.ndimage import distance_transform_edt

    params = MaskAugmentation(
        morph_px=3 if kind == "morph" else 0,
        elastic_px=3 if kind == "elastic" else 0,
        holes=0,
        islands=0,
        contain_px=10,
    )
    total_changed = 0
    for m_tr, m_obj in _object_masks(tiny_dataset):
        dist_in, dist_out = distance_transform_edt(m_tr), distance_transform_edt(~m_tr)
        for seed in range(4):
            out = augment_mask(m_tr, m_obj, params, np.random.default_rng(seed))
            grown, shrunk = out & ~m_tr, m_tr & ~out
            assert dist_out[grown].max(initial=0) <= 3 + 1
            assert dist_in[shrunk].max(initial=0) <= 3 + 1
            total_changed += int((out != m_tr).sum())
    assert total_changed > 0


def test_augmented_triplets_are_deterministic(tiny_dataset):
    _, _, samples = tiny_dataset
    params = MaskAugmentation(strength=1.5)
    a = triplets.sample_triplets(samples[0], size=64, augmentation=params, seed=3)
    b = triplets.sample_triplets(samples[0], size=64, augmentation=params, seed=3)
    clean = triplets.sample_triplets(samples[0], size=64)
    assert [t.object_id for t in a] == [t.object_id for t in clean]
    assert all((x.mask == y.mask).all() and (x.masked_input == y.masked_input).all() for x, y in zip(a, b, strict=True))
    assert any((x.mask != y.mask).any() for x, y in zip(a, clean, strict=True))
    assert all((x.target == y.target).all() for x, y in zip(a, clean, strict=True))  # the target stays clean
