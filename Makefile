# Two commands on a fresh machine:  make demo  and  make test.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# `make demo` installs the package alone (its core dependencies); `make test` adds the [dev] extra.
CORE_STAMP := $(VENV)/.core-stamp
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test lint docs package-check bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(CORE_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $(CORE_STAMP)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP) $(CORE_STAMP)

demo: $(CORE_STAMP)  ## paper Case 2: simulate, print the summary, write figures under out/case2
	$(BIN)/flexform simulate case2 --out out/case2

lint: $(STAMP)
	$(BIN)/ruff check flexform_drake tests benchmarks

test: $(STAMP) lint docs  ## the whole suite (slow tests included), on every core
	$(BIN)/python -m pytest -q -n auto --dist loadgroup

docs: $(STAMP)  ## the API reference (Sphinx, warnings are errors) into docs/api/_build/html
	$(BIN)/python -m sphinx -b html -E -W --keep-going -q docs/api docs/api/_build/html

package-check: $(STAMP)  ## the wheel installed into a fresh venv outside the repository, run there
	.ci/package_check $(BIN)/python

bench: $(STAMP)  ## every benchmark, figures printed as tables
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf out .pytest_cache docs/api/_build
