# The two commands of the README: `make demo` (the main job) and `make test` (the test suite).
# Both set up .venv on a fresh machine first, with the ray extra (so the test suite runs its Ray
# tests). torch is pinned to 2.13.0 when missing: on a machine without a GPU that is the CPU wheel
# on its disk, never a multi-GB CUDA download.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench-setup

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev,ray]"
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/voila demo --threads 1

test: setup
	$(VENV)/bin/pytest

bench-setup: setup
	$(PY) -m pip install -q -e ".[dev,bench]"
