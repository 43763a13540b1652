# Every target creates .venv/ on first use and installs the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
AQUACAL_VENV := .venv-aquacal
AQUACAL_STAMP := $(AQUACAL_VENV)/.installed-stamp
OPTV_VENV := .venv-optv
OPTV_STAMP := $(OPTV_VENV)/.installed-stamp

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml setup.py flatport/_native.cpp
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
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

# OpenPTV's own library (optv), for the io_openptv bench section only.
$(OPTV_STAMP):
	$(PYTHON) -m venv $(OPTV_VENV)
	$(OPTV_VENV)/bin/python -m pip install -q "optv==0.3.2"
	touch $(OPTV_STAMP)

bench: $(STAMP) $(AQUACAL_STAMP) $(OPTV_STAMP)
	$(PY) -m benchmarks --aquacal-python $(AQUACAL_VENV)/bin/python --out docs

clean:
	rm -rf $(VENV) $(AQUACAL_VENV) flatport-demo
