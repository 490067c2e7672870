# Two entry points for a fresh machine: `make run` (main job) and `make test` (test suite).
# Each creates the virtual environment and installs the package on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: run test fmus report bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/lasersteer run paper-static-helix --out results/paper-static-helix --plots wait

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

fmus: $(STAMP)
	$(BIN)/lasersteer build-fmus

report: $(STAMP)
	$(BIN)/lasersteer report

bench: $(STAMP)
	$(BIN)/python benchmarks/fmu_step.py
	$(BIN)/python benchmarks/closed_loop.py

clean:
	rm -rf build results
