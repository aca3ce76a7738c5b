# `make demo` and `make test` bootstrap a local .venv on first use; only Python >= 3.11 and make needed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow docs lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[test,docs]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/raytrace-jax demo -o showcase.png

# one worker per core (at most 4: each holds its own compiled programs), a test file per worker
# (its tests share compiled programs: --dist worksteal took 485 s against 482 s on 2 cores), in
# the order tests/conftest.py gives the files
XDIST := -n auto --maxprocesses 4 --dist loadfile --no-loadscope-reorder

test: $(STAMP)
	$(BIN)/python -m pytest -q $(XDIST)

# the long tests at LLVM's level 1: the level-0 build of two edge-term programs (a glass box
# at depth 4, a glass sphere) yields NaN that neither level 1, the default level, the
# uncompiled program nor a checkified one yields
test-slow: $(STAMP)
	XLA_FLAGS="$$XLA_FLAGS --xla_backend_optimization_level=1" $(BIN)/python -m pytest -q $(XDIST) -m slow

# the documentation site, into site/ (broken links and references fail the build)
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

lint: $(STAMP)
	$(BIN)/python -m pip install --quiet ruff
	$(BIN)/ruff check raytrace_jax tests examples benchmarks

clean:
	rm -rf $(VENV) showcase.png site
