# The README's two commands: `make run` (the main job) and `make test` (the test suite).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# CPU build of torch by default; a GPU user can run e.g. `make TORCH_SPEC="torch==2.13.0 --index-url ..." run`.
TORCH_SPEC ?= torch==2.13.0
STAMP := $(VENV)/.installed
LINTED := src tests bench studies examples

.PHONY: run test lint format bench results mutation clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(TORCH_SPEC)
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/teamgail quickstart --out runs/quickstart

test: lint
	$(BIN)/python -m pytest -n 2 tests

lint: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format $(LINTED)
	$(BIN)/ruff check --fix $(LINTED)

# Every results table of README.md and docs/results.md, and every figure, from the runs in results/;
# docs/performance.md's tables from the stored benchmark outputs in bench/output/.
results: $(STAMP)
	$(BIN)/teamgail report results --out docs
	$(BIN)/python bench/update_docs.py

bench: $(STAMP)
	$(BIN)/python bench/env_throughput.py

# Mutation testing of the maths modules (not part of `make test`); writes tests/mutation/result.json and docs/testing.md.
mutation: $(STAMP)
	nice -n 5 $(BIN)/python tests/mutation/run.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
