# surftrack — every target creates/uses the project's own virtual environment (.venv).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test test-all lint bench run base-check clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# CPU build of torch first, so nothing pulls a multi-GB CUDA wheel.
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	# [dev] = everything: the base install (the cell, the driver, the tuners), [train], the test
	# tools and the zoo; a robot PC installs the base alone (`pip install .`, see base-check)
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	# compile the per-cycle kernels once (numba caches them on disk; ≈ 15 s)
	$(BIN)/python -m surftrack_env.warmup
	touch $(STAMP)

setup: $(STAMP)

## Fast test suite (what CI runs).
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

## Everything, slow tests included.
test-all: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## The main job: train the default PPO tuner, evaluate it against the baselines, export it.
run: $(STAMP)
	$(BIN)/python train/main_job.py --out runs/main

## The base install (`pip install .`, no extras) in a fresh venv: no torch, and the driver's dry run
## against the virtual cell works in it (CI runs it after the tests).
base-check:
	PY=$(PY) .ci/base_install_check

bench: $(STAMP)
	$(BIN)/python -m surftrack_env.bench

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache
