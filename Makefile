# sb3_raif: `make demo` runs the main job end to end, `make test` the test suite.
# Both create .venv when it is missing and install the package with the pinned versions of
# constraints.txt (which also keeps pip on the CPU build of torch).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: install test test-slow lint format docs demo bench speed clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip setuptools wheel

$(STAMP): $(BIN)/python setup.py constraints.txt
	$(BIN)/pip install -c constraints.txt -e '.[all,test,docs]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -m "not slow" -n 2 --dist loadfile -q --durations=20

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# The documentation site (Sphinx); every warning is an error.
docs: $(STAMP)
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html

# On CPUs where MKL would run its generic kernels (AMD), the demo preloads the library that lets it
# use the CPU's own (sb3_raif/mkl_preload.py); elsewhere that command prints nothing.
demo: $(STAMP)
	$(BIN)/python -m sb3_raif.envs.showcase --out demo_output/env_contact_sheet.png
	shim="$$($(BIN)/python -m sb3_raif.mkl_preload --if-needed)"; \
	LD_PRELOAD="$$shim$${LD_PRELOAD:+ $$LD_PRELOAD}" $(BIN)/python -m sb3_raif.demo --out demo_output

bench: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m sb3_raif.envs.bench --all

speed: $(STAMP)
	$(BIN)/python benchmarks/speed.py

clean:
	rm -rf $(VENV) demo_output docs/_build .pytest_cache .ruff_cache
