# softbend: a newcomer's entry points. `make demo` and `make test` set everything up first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# Debian packages the project needs: the AVR toolchain, simavr for firmware-in-the-loop,
# avrdude to flash a Nano, chromium to test the HTML report as a person would; the
# shared libraries the PyPI gmsh wheel links (simulator.continuum's mesher: GL, GLU, X).
APT_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libelf-dev pkg-config \
                avrdude make gcc chromium \
                libglu1-mesa libgl1 libxcursor1 libxft2 libxinerama1 libgomp1
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup setup-system setup-python test test-fast test-load lint demo bench firmware firmware-sim \
        firmware-test flash clean

setup: setup-system setup-python

# Idempotent: apt-get runs (update, then install) only when a package is missing.
setup-system:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "setup: installing Debian packages:$$missing" >&2; \
	  $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >&2; \
	fi

# The venv is rebuilt only when pyproject.toml changes.
setup-python: $(VENV)/.installed
$(VENV)/.installed: pyproject.toml Makefile
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev,dask]'
	@touch $@

lint: setup-python
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# HYPOTHESIS_PROFILE=ci: derandomized examples (tests/conftest.py); plain pytest explores.
# Six pytest-xdist workers, one test file each at a time (module fixtures stay whole): most
# of the suite waits on real time (firmware paced to the wall clock, a browser; the whole
# suite's processes used 1,000 CPU-s in a 1,190 s run with four), so six share two cores; the longest
# files are collected first (tests/conftest.py, LONG_FILES_FIRST) and, with
# --no-loadscope-reorder, handed out first (xdist would otherwise order files by test count).
PYTEST_WORKERS ?= 6
test: setup lint
	HYPOTHESIS_PROFILE=ci $(VENV)/bin/pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

test-fast: setup
	HYPOTHESIS_PROFILE=ci $(VENV)/bin/pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not slow"

# the suite three times in a row with two CPU-bound processes beside it (timing holds), run
# as make test runs it; PYTEST_ARGS="tests/test_link.py ..." for a part
PYTEST_XDIST := -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder
test-load: setup
	$(PY) tests/run_under_load.py --load 2 --times 3 $(or $(PYTEST_ARGS),$(PYTEST_XDIST))

demo: setup
	$(VENV)/bin/softbend demo

bench: setup
	$(VENV)/bin/softbend bench link
	$(VENV)/bin/softbend bench sim
	$(VENV)/bin/softbend bench vision

firmware: setup-system
	$(MAKE) -C firmware

firmware-sim: setup-system
	$(MAKE) -C firmware sim

firmware-test: setup-system
	$(MAKE) -C firmware test

flash: setup-system
	$(MAKE) -C firmware flash PORT=$(PORT)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
	-$(MAKE) -C firmware clean
