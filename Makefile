# Two commands do all the set-up on a fresh machine with nothing but Python 3.11:
#   make demo   - creates .venv, installs swarm, runs the main job
#   make test   - creates .venv, installs swarm with its test extras, lints and runs the whole suite
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/swarm demo --out runs/demo

lint: $(STAMP)
	$(BIN)/ruff check swarm verification tests benchmarks examples
	$(BIN)/ruff format --check swarm verification tests benchmarks examples

test: lint
	$(BIN)/python -m pytest -q -n auto --dist loadfile -m "not serial"
	$(BIN)/python -m pytest -q -m serial

bench: $(STAMP)
	$(BIN)/python benchmarks/physics.py

clean:
	rm -rf $(VENV) runs
