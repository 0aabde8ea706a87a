# e2e-scale: two commands on a fresh machine (see README.md).
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-e2e test-all test-slurm sweep lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# Reinstall only when the package metadata changes; torch/torchvision come from this disk.
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[dev]'
	# format=trajdata: the INTERACTION reader's lanelet2 (docs/importers.md)
	$(BIN)/pip install -q -e '.[trajdata]'
	# commonroad-io pins protobuf 3.20 against trajdata's 3.19.4; its XML reader works with 3.19 (docs/importers.md)
	$(BIN)/pip install -q --no-deps 'commonroad-io==2026.1'
	# nuscenes-devkit 1.2 pins numpy<2 and shapely 2.0 (pip would downgrade numpy, shapely, opencv); runs on ours
	$(BIN)/pip install -q --no-deps 'nuscenes-devkit==1.2.0'
	touch $(STAMP)

setup: $(STAMP)  ## create .venv and install the project

demo: setup  ## the main job on the embedded default: the whole study on the synthetic world, ending in a report
	$(BIN)/e2e-scale pipeline profile=demo

test: setup  ## lint, then the test suite (slow end-to-end tests excluded)
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/pytest -q

test-e2e: setup  ## the slow end-to-end tests (tiny study with SIGKILLs, sharded builds, DDP, closed loop), not the sweeps
	$(BIN)/pytest -q --durations=10 -m 'slow and not sweep and not slurm'

test-all: setup  ## every test, slow ones included
	$(BIN)/pytest -q -m ''

# A private single-node SLURM cluster (scripts/slurm/start-cluster.sh) for the sweep tests; left running
# if it was already up, else stopped after the tests (only the daemons the script started).
SLURM_DIR ?= /tmp/e2e-scale-slurm
test-slurm: setup  ## the sweep tests: local launcher and a real SLURM cluster started (and stopped) here
	export E2E_SLURM_DIR=$(SLURM_DIR) SLURM_CONF=$(SLURM_DIR)/etc/slurm.conf; \
	was_up=0; sinfo -h >/dev/null 2>&1 && was_up=1; \
	scripts/slurm/start-cluster.sh || { [ $$was_up = 1 ] || scripts/slurm/stop-cluster.sh; exit 1; }; \
	E2E_SLURM_REQUIRED=1 $(BIN)/pytest -q --durations=10 -m 'slurm or sweep' tests/test_sweep.py tests/test_slurm.py; \
	status=$$?; [ $$was_up = 1 ] || scripts/slurm/stop-cluster.sh; exit $$status

# `make sweep`: the study's train+evaluate grid as one Hydra multirun, then fit-laws over it (README).
# SWEEP_PROFILE: profile whose ladder gives the rungs; LAUNCHER: basic | local | slurm;
# BACKBONES, CAMERAS, SEEDS: comma lists (e.g. rn18,rn50 / front,three / 0,1,2), empty: the profile's;
# SWEEP_ARGS: overrides for every stage (e.g. paths.root=/scratch/e2e train.max_steps=100);
# LAUNCHER_ARGS: launcher overrides for the sweep only (e.g. hydra.launcher.partition=gpu).
SWEEP_PROFILE ?= demo
LAUNCHER ?= basic
BACKBONES ?=
CAMERAS ?=
SEEDS ?=
SWEEP_ARGS ?=
LAUNCHER_ARGS ?=
STUDY = profile=$(SWEEP_PROFILE) $(if $(BACKBONES),'fit_laws.backbones=[$(BACKBONES)]') \
	$(if $(CAMERAS),'fit_laws.camera_sets=[$(CAMERAS)]') $(if $(SEEDS),'seeds=[$(SEEDS)]') $(SWEEP_ARGS)
sweep: setup  ## data stages, the train+evaluate grid of SWEEP_PROFILE through LAUNCHER, then fit-laws
	stages=$$($(BIN)/python scripts/sweep_grid.py --data-stages $(STUDY)) || exit 1; \
	for stage in $$stages; do $(BIN)/e2e-scale $$stage $(STUDY) || exit 1; done
	grid=$$($(BIN)/python scripts/sweep_grid.py $(STUDY)) && \
	$(BIN)/e2e-scale train-evaluate -m launcher=$(LAUNCHER) $(STUDY) $$grid $(LAUNCHER_ARGS)
	$(BIN)/e2e-scale fit-laws $(STUDY)

lint: setup
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/ruff format --check src tests benchmarks scripts

bench: setup  ## speed figures of every stage's benchmark script
	for script in benchmarks/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

clean:
	rm -rf outputs
