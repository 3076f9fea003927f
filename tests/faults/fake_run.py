"""`opacify ...` with a fake renderer, in a process of its own: for the fault tests that must crash or
kill a real run (its main process, a pool worker, the pool's manager) without waiting for Blender.

    python tests/faults/fake_run.py run RECIPE --out DIR [--workers 2] ...

Every sample is a random image and depth map whose meta.json agrees with the recipe (recipes with
outputs [transparent, depth]). OPACIFY_TEST_ABORT_KEYS names samples whose render calls os.abort(),
as a crashing Blender does; OPACIFY_TEST_SLOW_S sleeps that long per sample. Spawned pool workers
import this file as their main module, so they render fake samples too.
"""

import json
import os
import sys
import time

import numpy as np

from generator.image_codecs import encode_png, exr_bytes
from generator.run import worker
from generator.scene.description import sample_key

ABORT = set(filter(None, os.environ.get("OPACIFY_TEST_ABORT_KEYS", "").split(",")))
SLOW_S = float(os.environ.get("OPACIFY_TEST_SLOW_S", "0"))


class FakeRenderer:
    device_used = "cpu"

    def close(self):
        pass


def render_sample(self, scene_index, view_index):
    key = sample_key(scene_index, view_index)
    if key in ABORT:
        os.abort()
    time.sleep(SLOW_S)
    recipe = self.recipe
    index = scene_index * recipe.views_per_scene + view_index
    rng = np.random.default_rng(index)
    w, h = recipe.render.width, recipe.render.height
    meta = {
        "key": key,
        "index": index,
        "scene_index": scene_index,
        "view_index": view_index,
        "seed": recipe.seed,
        "width": w,
        "height": h,
        "scene": {"dropped": []},
    }
    return key, {
        "transparent.png": encode_png(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)),
        "depth.exr": exr_bytes({"Z": rng.uniform(0.1, 1, (h, w)).astype(np.float32)}),
        "meta.json": json.dumps(meta).encode(),
    }


worker.make_renderer = lambda *args, **kwargs: FakeRenderer()
worker.Worker.render_sample = render_sample

if __name__ == "__main__":
    from generator.cli import main

    sys.exit(main(sys.argv[1:]))
