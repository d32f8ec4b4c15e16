# ibl_dr — the two commands (see README):
#   make demo   set everything up, then run the main job on the embedded default scene
#   make test   set everything up, then lint and run the tests
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
SCENE ?= scenes/courtyard
# caches (frames, references, benchmark maps) stay in the checkout for the make targets
export IBL_DR_CACHE ?= $(CURDIR)/.cache

.PHONY: setup demo test unit lint format scenes clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(BIN)/ibl-dr demo --scene $(SCENE) --out results/demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest -n auto --maxprocesses=4 --dist loadfile

unit: setup
	$(BIN)/python -m pytest -m "not mitsuba and not gl"

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

scenes: setup
	$(BIN)/python scripts/build_scenes.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
