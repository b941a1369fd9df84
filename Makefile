# The two commands of the README. Both set up .venv from scratch if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
SCENE ?= sabo_dam_seed

.PHONY: setup run test lint

$(BIN)/jdem: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[test]"
	touch $(BIN)/jdem

setup: $(BIN)/jdem

# Main job: the paper's sabo-dam dam-break scene, then its pictures.
run: setup
	$(BIN)/jdem run $(SCENE) -o runs/$(SCENE).h5 --force
	$(BIN)/jdem plot runs/$(SCENE).h5 --out runs/$(SCENE) --animate --force

# The test suite (what CI runs), on two worker processes (CI has two cores; most of the suite is
# single-threaded XLA compilation), whole files per worker so module fixtures are built once
# (each notebook is a unit of its own: tests/conftest.py).
test: setup
	$(BIN)/ruff check jdem tests calibration benchmarks
	$(BIN)/python -m pytest -q --durations=15 -n 2 --dist loadgroup
