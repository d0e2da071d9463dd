# Quick start: `make run` (main job on the built-in scenario) and `make test` (test suite).
# Both create .venv with everything installed on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/icenav run --out icenav-output

# --dist loadgroup: a module marked xdist_group runs on one worker, so its costly module
# fixtures are built once rather than on both (the others are spread as they come)
test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

# Benchmarks print their figures (ratios against a baseline run in the same process); sizes
# here fit a 2-core, 24 GB machine in a few minutes. Each script's --help lists larger settings.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_interpolation.py
	$(BIN)/python benchmarks/bench_solver.py --scales default
	$(BIN)/python benchmarks/bench_rollouts.py
	$(BIN)/python benchmarks/bench_scale.py --cells 2000 1000 --days 15 --rollouts 100
	$(BIN)/python benchmarks/bench_risk.py
	$(BIN)/python benchmarks/bench_belief.py
	$(BIN)/python benchmarks/bench_oracle.py

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) icenav-output
