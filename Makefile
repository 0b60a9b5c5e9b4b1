# Two entry points for a fresh machine (see README): `make reproduce` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: setup reproduce test clean

$(BIN)/.installed: pyproject.toml scripts/setup_system.sh
	bash scripts/setup_system.sh
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	# compile the numba kernels now (CP and SP in two processes), not in the user's first run
	$(BIN)/python -m rsip.fast.warmup
	touch $@

setup: $(BIN)/.installed

reproduce: setup
	MUJOCO_GL=egl $(BIN)/rsip reproduce --out $(OUT)

test: setup
	bash scripts/setup_system.sh --browser
	MUJOCO_GL=egl $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) $(OUT)
