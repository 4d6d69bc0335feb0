# Set-up contract: `make bench` and `make test` create .venv when missing, install torch 2.13.0
# (a CPU wheel lies on disk here), then the project with its test extras, and check the GL libraries.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH_WHEEL := $(wildcard /opt/wheels/torch-2.13.0+cpu-*.whl)
TORCH_SPEC := $(if $(TORCH_WHEEL),$(firstword $(TORCH_WHEEL)),torch==2.13.0)
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: setup gl bench test clean-venv

setup: $(STAMP) gl

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -c "import torch; assert torch.__version__.startswith('2.13.0')" 2>/dev/null \
		|| $(BIN)/pip install -q "$(TORCH_SPEC)"
	$(BIN)/pip install -q -e ".[test]"
	$(BIN)/python -c "import importlib.metadata as m; m.version('sionna-rt')" 2>/dev/null || $(BIN)/pip install -q --no-deps sionna-rt==2.2.0
	touch $(STAMP)

gl:
	@bash .ci/check_gl.sh

bench: setup
	$(BIN)/l2s bench --config quick --out results/quick

test: setup
	$(BIN)/python -m pytest

clean-venv:
	rm -rf $(VENV)
