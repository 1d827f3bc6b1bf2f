# Set-up is two commands: `make demo` and `make test`.  Each creates .venv if it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test,plot]"
	touch $(STAMP)

.PHONY: demo test test-quick bench
demo: $(STAMP)
	$(BIN)/mpsjax run configs/swirl2d.yaml --out runs/swirl2d

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist worksteal --durations=25 tests

# while iterating: everything but the long physics runs (marked heavy); CI runs `make test`
test-quick: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist worksteal -m "not heavy" tests

bench: $(STAMP)
	$(BIN)/python scripts/bench.py
