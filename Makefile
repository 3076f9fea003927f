# Opacify: `make demo` renders the quickstart dataset, `make test` runs `make lint` and the whole suite.
# Both create the virtual environment first (Python 3.11, pinned dependencies from pyproject.toml).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= data/quickstart
# Blender 4.5 LTS compatibility environment (the same pins, bpy swapped)
BPY45  ?= 4.5.15
VENV45 ?= .venv-bpy45

DIST   ?= dist

.PHONY: setup demo lint test test-fast bench clean docs addon

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@# Best effort, as root with apt: libLLVM >= 16 for Mitsuba's fast LLVM variants (else the scalar
	@# variant runs) and Chromium for the HTML report test (else that one test skips).
	@missing=""; ls /usr/lib/*/libLLVM-19.so* >/dev/null 2>&1 || missing="libllvm19"; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	if [ -n "$$missing" ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing Debian packages:$$missing"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null) \
	    || echo "could not install$$missing: see docs/quickstart.md"; \
	fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

demo: setup
	$(BIN)/opacify run recipes/quickstart.yaml --out $(OUT)

# ruff (lint + format check) and the import-linter layers contract of pyproject.toml
LINTED := generator tests bench blender_addon
lint: setup
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/lint-imports

# The whole suite over pytest-xdist workers (one per core; --dist loadfile keeps a file's module
# fixtures in one worker, tests/conftest.py shares the rendered datasets between them), then the tests of
# the Blender 4.5 compatibility shim (generator/render/cycles/compat.py: passes, materials, the add-on's
# scene reader, the IR projector) under bpy 4.5.
PYTEST_WORKERS ?= 2
SHIM_TESTS := tests/test_render.py tests/test_addon.py tests/test_stereo.py
test: lint $(VENV45)/.installed
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --durations=15
	@echo "== Blender 4.5 LTS (bpy $(BPY45)): the compatibility shim's tests =="
	$(VENV45)/bin/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile $(SHIM_TESTS)

# The fast tier: no render engine (marker `render`) and nothing that takes seconds (marker `slow`, see
# tests/conftest.py); under a minute on 2 cores. `make test` (CI) still runs the whole suite.
test-fast: setup
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) -m "not render and not slow"

test-blender45: $(VENV45)/.installed
	$(VENV45)/bin/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile $(SHIM_TESTS)

$(VENV45)/.installed: pyproject.toml $(VENV)/.installed
	test -x $(VENV45)/bin/python || $(PYTHON) -m venv $(VENV45)
	$(VENV45)/bin/python -m pip install --quiet --upgrade pip
	@# the shim's tests need no torch, Ray, Hugging Face or object-store packages: those stay out
	$(BIN)/python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
	heavy = ('torch', 'datasets', 'pyarrow', 'pandas', 'ray', 'moto', 's3fs', 'boto', 'aiobotocore', 'pycocotools', 'websocket'); \
	print('\n'.join([d for d in p['dependencies'] if not d.startswith('bpy')] + ['bpy==$(BPY45)'] \
	+ [d for d in p['optional-dependencies']['test'] if not d.startswith(heavy)]))" > $(VENV45)/requirements.txt
	$(VENV45)/bin/python -m pip install --quiet -r $(VENV45)/requirements.txt
	$(VENV45)/bin/python -m pip install --quiet --no-deps -e .
	touch $@
bench: setup
	$(BIN)/python bench/bench_pipeline.py

docs: setup
	$(BIN)/python -m generator.docgen > docs/recipe-reference.md

addon:  # the installable extension zip (same layout as `blender --command extension build`)
	mkdir -p $(DIST)
	$(BIN)/python -c "import sys, tomllib, zipfile, pathlib; \
	m = tomllib.loads(pathlib.Path('blender_addon/blender_manifest.toml').read_text()); \
	out = pathlib.Path('$(DIST)') / f\"{m['id']}-{m['version']}.zip\"; \
	z = zipfile.ZipFile(out, 'w', zipfile.ZIP_DEFLATED); \
	[z.write(p, p.relative_to('blender_addon')) for p in sorted(pathlib.Path('blender_addon').rglob('*')) \
	 if p.is_file() and '__pycache__' not in p.parts]; z.close(); print(out)"

clean:
	rm -rf $(VENV) data .pytest_cache
