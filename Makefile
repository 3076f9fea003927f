# Opacify: `make demo` renders the quickstart dataset, `make test` runs the whole suite.
# Both create the virtual environment first (Python 3.11, pinned dependencies from pyproject.toml).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= data/quickstart

.PHONY: setup demo test bench clean docs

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

clean:
	rm -rf $(VENV) data .pytest_cache
