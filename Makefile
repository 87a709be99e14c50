# bgc: the two commands of the README, plus lint and benchmarks.
# Every target creates .venv and installs the project first if needed.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
MODEL  ?= models/single_link_manipulator.yaml

.PHONY: run test lint bench bench-peers bench-observer bench-doc clean

# test workers (pytest-xdist): one per core of this machine kind; TEST_WORKERS=0 runs in one process
TEST_WORKERS ?= 2

# chain sizes of bench-peers, e.g. `make bench-peers PEERS_N="5 10"` for a short check
PEERS_N ?= 5 20 50

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/bgc compile $(MODEL)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

lint: $(STAMP)
	$(BIN)/ruff check bgc bondgraph codegen synthesis simulation tests benchmarks
	$(BIN)/ruff format --check bgc bondgraph codegen synthesis simulation tests benchmarks
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/chain.py

bench-observer: $(STAMP)
	$(BIN)/python benchmarks/lmi_solvers.py
	$(BIN)/python benchmarks/observer_synthesis.py

# Each peer gets its own venv under benchmarks/.peers/ (pip only); the record goes to build/bench/.
bench-peers: $(STAMP)
	$(BIN)/python benchmarks/peers.py --n $(PEERS_N)

# The tables of docs/performance.md from the records in benchmarks/results/.
bench-doc: $(STAMP)
	$(BIN)/python benchmarks/record.py

clean:
	rm -rf build $(VENV) *.egg-info .pytest_cache .mypy_cache .ruff_cache .hypothesis
