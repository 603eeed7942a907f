# Quick start on a fresh clone:  make demo   (the main job)   and   make test
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
# torch and torchvision are pinned to the builds this project is tested with
TORCH_PINS = torch==2.14.1 torchvision==0.29.1

.PHONY: install demo test lint format clean-runs

# what the demo needs (the package and matplotlib); the tests add the dev extras
# (pytest, ruff, submitit, onnx, onnxruntime), so `make demo` on a fresh clone installs less
$(VENV)/.base-installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH_PINS)
	$(PY) -m pip install --quiet -e '.[plot]'
	touch $@

$(VENV)/.installed: $(VENV)/.base-installed
	$(PY) -m pip install --quiet -e '.[dev,plot]'
	touch $@

install: $(VENV)/.installed

demo: $(VENV)/.base-installed
	$(VENV)/bin/semstereo demo

test: install
	$(PY) -m pytest

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean-runs:
	rm -rf runs
