# rltool: `make run` sets everything up and runs the main job; `make test` runs the whole suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export RLTOOL_DB ?= $(CURDIR)/rltool.db

.PHONY: run test lint bench clean venv

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/rltool run --config experiments/fuzzy/demo-pretrain.toml
	$(BIN)/rltool run --config experiments/fuzzy/demo-switch.toml
	$(BIN)/rltool run --config experiments/fuzzy/demo.toml
	$(BIN)/rltool analyze fuzzy-demo

test: $(STAMP)
	$(BIN)/ruff check rltool tests bench plugins_contrib experiments
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check rltool tests bench plugins_contrib experiments

bench: $(STAMP)
	$(BIN)/python bench/bench_core.py

clean:
	rm -rf $(VENV) rltool.db rltool.db-wal rltool.db-shm rltool-artifacts
