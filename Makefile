# The two commands of the README: `make demo` and `make test`. Both create .venv on first use
# (Python 3.11 and pip only) and are fast on a second run (the install is skipped when
# pyproject.toml has not changed).
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint env clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "musclemon needs $(PYTHON) on PATH"; exit 1; }
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

env: $(STAMP)

demo: $(STAMP)
	$(BIN)/musclemon demo $(ARGS)

test: $(STAMP)
	$(BIN)/python tools/ensure_test_deps.py
	$(BIN)/ruff check .
	$(BIN)/python -m pytest $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
