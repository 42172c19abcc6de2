# Two commands on a fresh machine:  make demo  and  make test.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)  ## paper Case 2: simulate, print the summary, write figures under out/case2
	$(BIN)/flexform simulate case2 --out out/case2

lint: $(STAMP)
	$(BIN)/ruff check flexform_drake tests benchmarks

test: $(STAMP) lint  ## the whole suite (slow tests included), on every core
	$(BIN)/python -m pytest -q -n auto

bench: $(STAMP)  ## every benchmark, figures printed as tables
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf out .pytest_cache
