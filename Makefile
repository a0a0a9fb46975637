PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000
DB ?= sqlite:///var/phasedna.db

.PHONY: run test lint bench clean openapi

# pip shows what it collects and installs (the first install takes a few minutes)
PIP := $(BIN)/python -m pip install --progress-bar on --no-input

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(PIP) --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	@echo "installing phasedna and its dependencies into $(VENV)"
	$(BIN)/python -m pip install --progress-bar on --no-input -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	@echo "installing phasedna with the dev extras into $(VENV)"
	$(PIP) -e '.[dev]'
	touch $(VENV)/.installed $@

# pgvector for any x86-64 in the venv's pgserver tree (once per venv; a failure is one line and
# the suite still runs: the pgvector tests then check the refusal of the wheel's library)
$(VENV)/.pgvector-portable: $(VENV)/.installed-dev .ci/pgvector-portable.sh
	bash .ci/pgvector-portable.sh $(BIN)/python && touch $@ || true

run: $(VENV)/.installed
	mkdir -p var
	$(BIN)/phasedna serve --host $(HOST) --port $(PORT) --db $(DB)

test: lint $(VENV)/.pgvector-portable
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -n auto --dist loadfile

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check solver service tests bench
	$(BIN)/ruff format --check solver service tests bench
	$(BIN)/mypy solver service
	$(BIN)/mypy --strict --follow-imports=silent service/store
	$(BIN)/mypy --strict --follow-imports=silent service/jobs

openapi: $(VENV)/.installed
	$(BIN)/python -m service.openapi_export openapi.yaml

bench: $(VENV)/.installed-dev
	$(BIN)/python bench/spectrum_vs_lapy.py
	$(BIN)/python bench/phase_grid.py
	$(BIN)/python bench/describe_cost.py

clean:
	rm -rf $(VENV) var .pytest_cache
