# atgjax: all set-up happens here, into an in-repo virtual environment at .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
CONFIG ?= configs/socket_placement.yaml
OUT ?= results/socket_placement
export MUJOCO_GL ?= egl

.PHONY: setup setup-dev sysdeps run test bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e .
	touch $@

# open3d (the reference for our RANSAC / clustering tests) needs the system's libusb-1.0.
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    echo "installing libusb-1.0-0 for open3d"; apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
	  else echo "warning: open3d needs libusb-1.0 (Debian/Ubuntu: sudo apt-get install libusb-1.0-0)"; fi; \
	fi

$(VENV)/.installed-dev: $(VENV)/.installed | sysdeps
	$(BIN)/pip install -q -e ".[dev]"
	# PyTorch is the reference network for tests and benchmarks (never a runtime dependency).
	$(BIN)/pip install -q torch==2.13.0
	touch $@

setup: $(VENV)/.installed
setup-dev: $(VENV)/.installed-dev

# The main job: the socket-placement study on the embedded defaults.
run: setup
	$(BIN)/atgjax run $(CONFIG) --out $(OUT)

# A benchmark, ours beside its reference: `make bench NAME=likelihood` (add QUICK= for the full sizes).
NAME ?= likelihood
QUICK ?= --quick
bench: setup-dev
	$(BIN)/atgjax bench $(NAME) $(QUICK)

# The test suite (what CI runs): 2 pytest-xdist workers (the suite is compile-bound and one process keeps about
# one of the 2 CI cores busy), each test file whole on one worker (its module fixtures built once), the files in
# tests/conftest.py's longest-first order; prints the 20 slowest tests. TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2
test: setup-dev
	$(BIN)/python -m pytest -q --durations=20 $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder)

# The CLI's compile cache (~/.cache/atgjax/jax, or $$ATGJAX_JAX_CACHE) is shared across checkouts: not removed here.
clean:
	rm -rf $(VENV) .jax_cache results
