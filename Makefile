# Every target creates .venv/ on first use and installs the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
AQUACAL_VENV := .venv-aquacal
AQUACAL_STAMP := $(AQUACAL_VENV)/.installed-stamp
# The exact set that make test and CI install (the tested upper ends of pyproject.toml's ranges)
CONSTRAINTS := constraints.txt
# make test-oldest: the lower bounds of those ranges, in a venv of their own
OLDEST_VENV := .venv-oldest

.PHONY: demo test test-oldest bench lint clean

$(STAMP): pyproject.toml setup.py flatport/_native.cpp $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c $(CONSTRAINTS) -e ".[test]"
	touch $(STAMP)

# AquaCal pins another OpenCV, so it lives in its own environment (benchmarks only).
$(AQUACAL_STAMP):
	$(PYTHON) -m venv $(AQUACAL_VENV)
	$(AQUACAL_VENV)/bin/python -m pip install -q --upgrade pip
	$(AQUACAL_VENV)/bin/python -m pip install -q "aquacal==2.1.0"
	touch $(AQUACAL_STAMP)

demo: $(STAMP)
	$(VENV)/bin/flatport demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: $(STAMP) lint
	$(PY) -m pytest -q -n 2

# Once before each release: the suite on the lower bounds of every declared range (.ci/lower_bounds.py),
# installed afresh into .venv-oldest (other packages resolve to their newest compatible versions).
test-oldest:
	rm -rf $(OLDEST_VENV)
	$(PYTHON) -m venv $(OLDEST_VENV)
	$(OLDEST_VENV)/bin/python -m pip install -q --upgrade pip
	$(PYTHON) .ci/lower_bounds.py > $(OLDEST_VENV)/lower-bounds.txt
	$(OLDEST_VENV)/bin/python -m pip install -q -c $(OLDEST_VENV)/lower-bounds.txt -e ".[test]"
	FLATPORT_LOWER_BOUNDS=$(OLDEST_VENV)/lower-bounds.txt $(OLDEST_VENV)/bin/python -m pytest -q -n 2

bench: $(STAMP) $(AQUACAL_STAMP)
	$(PY) -m benchmarks --aquacal-python $(AQUACAL_VENV)/bin/python --out docs

clean:
	rm -rf $(VENV) $(AQUACAL_VENV) $(OLDEST_VENV) flatport-demo
