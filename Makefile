# atgjax: all set-up happens here, into an in-repo virtual environment at .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
CONFIG ?= configs/socket_placement.yaml
OUT ?= results/socket_placement
export MUJOCO_GL ?= egl

.PHONY: setup setup-dev run test bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed
	$(BIN)/pip install -q -e ".[dev]"
	# PyTorch is the reference network for tests and benchmarks (never a runtime dependency).
	$(BIN)/pip install -q torch==2.13.0
	touch $@

setup: $(VENV)/.installed
setup-dev: $(VENV)/.installed-dev

# The main job: the socket-placement study on the embedded defaults.
run: setup
	$(BIN)/atgjax run $(CONFIG) --out $(OUT)

# The test suite (what CI runs).
test: setup-dev
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) .jax_cache results
