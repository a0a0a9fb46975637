PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000
DB ?= sqlite:///var/phasedna.db

.PHONY: run test lint bench clean openapi

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(VENV)/.installed $@

run: $(VENV)/.installed
	mkdir -p var
	$(BIN)/phasedna serve --host $(HOST) --port $(PORT) --db $(DB)

test: lint
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -n auto --dist loadfile

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check solver service tests bench
	$(BIN)/ruff format --check solver service
	$(BIN)/mypy solver service

openapi: $(VENV)/.installed
	$(BIN)/python -m service.openapi_export openapi.yaml

bench: $(VENV)/.installed-dev
	$(BIN)/python bench/spectrum_vs_lapy.py
	$(BIN)/python bench/phase_grid.py
	$(BIN)/python bench/describe_cost.py

clean:
	rm -rf $(VENV) var .pytest_cache
