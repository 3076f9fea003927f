"""The synthetic datasets (tests/synthetic.py) that the fast tier's reader and exporter tests read:
a valid dataset of the recipe, with passes that agree with the independent ray cast."""

from __future__ import annotations

import numpy as np
from raycast import intersect, pinhole_rays

from generator.dataset.manifest import read_manifest
from generator.dataset.members import member_names
from generator.dataset.verify import verify
from generator.scene.objects.meshes import load_ply


def test_synthetic_dataset_is_what_a_run_writes(synthetic):
    recipe, root, samples = synthetic
    assert verify(root) == []
    manifest = read_manifest(root)
    assert manifest["complete"] and manifest["members"] == member_names(recipe)
    assert [s["__key__"] for s in samples] == ["s0000000_v000", "s0000000_v001", "s0000001_v000"]
    assert len(manifest["shards"]) == 2  # samples_per_shard 2: shard order and shuffling are testable
    for s in samples:
        assert s["meta"]["render"]["renderer"] == "synthetic"
        assert (s["mask_tr"] > 0).any() and (s["mask_obj"][s["mask_tr"] > 0] > 0).all()
        np.testing.assert_array_equal(s["depth"] > 0, s["mask_obj"] > 0)
        glass = s["mask_tr"] > 0
        assert np.abs(s["transparent"].astype(int) - s["opaque"])[glass].mean() > 5  # the twin differs on glass
        np.testing.assert_array_equal(s["transparent"][~glass], s["opaque"][~glass])  # and only there


def test_zbuffer_agrees_with_the_ray_cast(synthetic):
    """At 80 random pixels of each sample, the first surface the ray cast finds among all meshes is
    the z-buffer's: same object, same z-depth (float32 rounding)."""
    _, root, samples = synthetic
    rng = np.random.default_rng(0)
    for s in samples:
        meta = s["meta"]
        K, c2w = np.array(meta["K"]), np.array(meta["cam_to_world"])
        _, dirs, _ = pinhole_rays(K, c2w, meta["width"], meta["height"])
        tris, ids = [], []
        for o in meta["objects"]:
            verts, faces, _ = load_ply(root / o["mesh"])
            m = np.array(o["object_to_world"])
            tris.append((verts.astype(np.float64) @ m[:3, :3].T + m[:3, 3])[faces])
            ids.append(np.full(len(faces), o["id"]))
        tris, ids = np.concatenate(tris), np.concatenate(ids)
        pick = rng.choice(len(dirs), 80, replace=False)
        t, j = intersect(c2w[:3, 3], dirs[pick], tris)
        np.testing.assert_array_equal(s["mask_obj"].ravel()[pick], np.where(np.isfinite(t), ids[j], 0))
        hit = np.isfinite(t)
        np.testing.assert_allclose(s["depth"].ravel()[pick][hit], t[hit], rtol=1e-6)
