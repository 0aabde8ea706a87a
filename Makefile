# e2e-scale: two commands on a fresh machine (see README.md).
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-all lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# Reinstall only when the package metadata changes; torch/torchvision come from this disk.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)  ## create .venv and install the project

demo: setup  ## the main job on the embedded default: the whole study on the synthetic world, ending in a report
	$(BIN)/e2e-scale pipeline profile=demo

test: setup  ## lint, then the test suite (slow end-to-end tests excluded)
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/pytest -q

test-all: setup  ## every test, slow ones included
	$(BIN)/pytest -q -m ''

lint: setup
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/ruff format --check src tests benchmarks scripts

bench: setup  ## speed figures of every stage's benchmark script
	for script in benchmarks/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

clean:
	rm -rf outputs
