# Two set-up commands; both work on a fresh machine with only Python and pip.
#   make reproduce   create .venv, install the package, run the main job
#   make test        create .venv, install with the test extras, run the tests
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: reproduce test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

reproduce: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	$(BIN)/tactile-recovery reproduce all --out results

test: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m pytest

bench: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	$(BIN)/python benchmarks/bench_sim.py

clean:
	rm -rf results .pytest_cache .hypothesis src/*.egg-info
