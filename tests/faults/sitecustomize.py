"""Test-only crash injection; production code has no hook for it.

Python imports `sitecustomize` at start-up from the first folder on its path that has one. The
fault tests put this folder first on PYTHONPATH (`FAULTS_PYTHONPATH` in tests/conftest.py) for
`opacify run`, its pool workers and Ray actors, and name samples in OPACIFY_TEST_ABORT_KEYS
("s0000002_v000,..."): a worker then calls os.abort() right before rendering one of them, which is
what a crashing Blender looks like to the pipeline.
"""

import os

_KEYS = set(filter(None, os.environ.get("OPACIFY_TEST_ABORT_KEYS", "").split(",")))

if _KEYS:
    from generator.run.worker import Worker
    from generator.scene.description import sample_key

    _render_sample = Worker.render_sample

    def _abort_on_named_keys(self, scene_index, view_index):
        if sample_key(scene_index, view_index) in _KEYS:
            os.abort()
        return _render_sample(self, scene_index, view_index)

    Worker.render_sample = _abort_on_named_keys
