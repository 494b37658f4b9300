# Two set-up commands: `make demo` and `make test` (see README).
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin

# One BLAS thread: on 2 cores the default two threads lose heavily as soon as anything else runs,
# and win nothing on an idle machine (benchmarks/results/benchmarks.md).
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: demo test check lint bench reproduce clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/stochsynth run --out demo-output

# Everything (what CI runs); the slowest tests are listed at the end.
test: lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q --durations=15

# The developer's fast loop: lint, types and the tests not marked slow.
check: lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -m "not slow" --durations=10

# ruff always; pyright (basic) needs Node.js, which the set-up contract does not promise: it is
# skipped with a message when no `node` is on the PATH.
lint: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks tools
	@if command -v node >/dev/null 2>&1; then $(BIN)/pyright; else echo "pyright skipped: no Node.js on this machine"; fi

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/run.py

reproduce: $(VENV)/.installed
	$(BIN)/python benchmarks/reproduce.py --out docs/reproduction.md

clean:
	rm -rf $(VENV) demo-output .pytest_cache .hypothesis
