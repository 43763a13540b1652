# Every target creates .venv/ on first use and installs the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
AQUACAL_VENV := .venv-aquacal
AQUACAL_STAMP := $(AQUACAL_VENV)/.installed-stamp
OPTV_VENV := .venv-optv
OPTV_STAMP := $(OPTV_VENV)/.installed-stamp
PYCOLMAP_VENV := .venv-pycolmap
PYCOLMAP_STAMP := $(PYCOLMAP_VENV)/.installed-stamp
# The exact set that make test and CI install (the tested upper ends of pyproject.toml's ranges)
CONSTRAINTS := constraints.txt
# make test-oldest: the lower bounds of those ranges, in a venv of their own
OLDEST_VENV := .venv-oldest

.PHONY: demo test test-oldest docs bench lint clean browser test-browser

$(STAMP): pyproject.toml setup.py flatport/_native.cpp $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c $(CONSTRAINTS) -e ".[test,docs]"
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

test: $(STAMP) lint docs
	$(PY) -m pytest -q -n 2

# OpenPTV's own library (optv), for the io_openptv bench section only.
$(OPTV_STAMP):
	$(PYTHON) -m venv $(OPTV_VENV)
	$(OPTV_VENV)/bin/python -m pip install -q "optv==0.3.2"
	touch $(OPTV_STAMP)

# COLMAP's own library (pycolmap), for the io_colmap bench section only.
$(PYCOLMAP_STAMP):
	$(PYTHON) -m venv $(PYCOLMAP_VENV)
	$(PYCOLMAP_VENV)/bin/python -m pip install -q "pycolmap==4.2.1"
	touch $(PYCOLMAP_STAMP)
# The reference (every public name: .ci/check_reference.py) and the workflow pages (docs/gen_workflows.py runs
# each command and writes its real output), built by mkdocs in strict mode into build/site/.
docs: $(STAMP)
	$(PY) docs/gen_workflows.py docs/workflows
	$(VENV)/bin/mkdocs build --strict --quiet
	$(PY) .ci/check_reference.py build/site/objects.inv

# Once before each release: the suite on the lower bounds of every declared range (.ci/lower_bounds.py),
# installed afresh into .venv-oldest (other packages resolve to their newest compatible versions).
test-oldest:
	rm -rf $(OLDEST_VENV)
	$(PYTHON) -m venv $(OLDEST_VENV)
	$(OLDEST_VENV)/bin/python -m pip install -q --upgrade pip
	$(PYTHON) .ci/lower_bounds.py > $(OLDEST_VENV)/lower-bounds.txt
	$(OLDEST_VENV)/bin/python -m pip install -q -c $(OLDEST_VENV)/lower-bounds.txt -e ".[test]"
	FLATPORT_LOWER_BOUNDS=$(OLDEST_VENV)/lower-bounds.txt $(OLDEST_VENV)/bin/python -m pytest -q -n 2
# `flatport measure`'s page in a real browser: Debian's headless Chromium and its driver (apt, when missing).
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
		SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); $$SUDO apt-get update -q && \
		DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q chromium chromium-driver; \
	fi

test-browser: $(STAMP) browser
	$(PY) -m tests.measure_browser

bench: $(STAMP) $(AQUACAL_STAMP) $(OPTV_STAMP) $(PYCOLMAP_STAMP)
	$(PY) -m benchmarks --aquacal-python $(AQUACAL_VENV)/bin/python --out docs

clean:
	rm -rf $(VENV) $(AQUACAL_VENV) $(OLDEST_VENV) flatport-demo
