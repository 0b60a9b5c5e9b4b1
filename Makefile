# Two entry points for a fresh machine (see README): `make reproduce` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: setup reproduce test clean docs docs-check docs-clean

$(BIN)/.installed: pyproject.toml scripts/setup_system.sh
	bash scripts/setup_system.sh
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	# compile every numba kernel the public API runs now (two processes), not in the user's first run
	$(BIN)/python -m rsip.sim.warmup
	touch $@

setup: $(BIN)/.installed

reproduce: setup
	MUJOCO_GL=egl $(BIN)/rsip reproduce --out $(OUT)

test: setup
	bash scripts/setup_system.sh --browser
	MUJOCO_GL=egl $(BIN)/python -m pytest -q

# The documentation (docs/): `make docs` builds docs/_build/html with warnings as errors; its results
# pages read out/ after `make reproduce`, otherwise the build runs the main job without its videos
# once (docs/_build/results). `make docs-check` opens pages in headless Chromium.
DOCS_PAGES := docs/_build/html/index.html docs/_build/html/gallery/plot_02_fig5.html

$(BIN)/.docs-installed: $(BIN)/.installed pyproject.toml
	$(BIN)/pip install --quiet -e ".[docs]"
	touch $@

docs: $(BIN)/.docs-installed
	MUJOCO_GL=egl $(BIN)/python -m sphinx -W --keep-going -b html docs docs/_build/html

docs-check: docs
	bash scripts/setup_system.sh --browser
	$(BIN)/python docs/check_html.py $(DOCS_PAGES) --screenshot-dir docs/_build/screenshots

docs-clean:
	rm -rf docs/_build docs/_generated docs/api/generated docs/api/index.rst docs/gallery

clean:
	rm -rf $(VENV) $(OUT)
