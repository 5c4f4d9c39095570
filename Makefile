# The README's two commands go through here:  `make study`  and  `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: setup study test test-all bench lint clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[test,plot]"
	touch $(STAMP)

setup: $(STAMP)

## The paper's study end to end (short default budget) -> report/
study: setup
	$(PY) -m jaxpole study --out report

## The test suite (slow end-to-end checks excluded; `make test-all` runs them too)
test: setup
	$(PY) -m pytest -q -m "not slow" -n 2 --dist load

test-all: setup
	$(PY) -m pytest -q -n 2 --dist load

bench: setup
	$(PY) benchmarks/run_all.py --json benchmarks/results.json

lint: setup
	$(PY) -m ruff check jaxpole tests benchmarks train eval

clean:
	rm -rf $(VENV) report .pytest_cache
