# Opacify: `make demo` renders the quickstart dataset, `make test` runs the whole suite.
# Both create the virtual environment first (Python 3.11, pinned dependencies from pyproject.toml).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= data/quickstart

DIST   ?= dist

.PHONY: setup demo test bench clean docs addon

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@# Best effort: Mitsuba's fast LLVM variants need libLLVM >= 16; without it the scalar variant runs.
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && ! ls /usr/lib/*/libLLVM-19.so* >/dev/null 2>&1; then \
	  echo "installing libllvm19 (Mitsuba LLVM backend)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null) \
	    || echo "libllvm19 not installed: Mitsuba will use its scalar variant"; \
	fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

demo: setup
	$(BIN)/opacify run recipes/quickstart.yaml --out $(OUT)

test: setup
	$(BIN)/python -m pytest -q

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
