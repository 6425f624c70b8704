# torquecomp: `make demo` runs the main job, `make test` runs every check.
# Both set themselves up: a local virtual environment in .venv with the package
# installed (editable) and the extras they need.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.torquecomp-installed

.PHONY: all setup demo test lint typecheck pytest clean

all: test

$(STAMP): pyproject.toml tools/setup-venv.sh
	PYTHON=$(PYTHON) sh tools/setup-venv.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/torquecomp dbc decode dbc/samples/paper_faults.log

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

pytest: setup
	$(BIN)/python -m pytest

test: lint typecheck pytest

clean:
	rm -rf $(VENV) build .pytest_cache .mypy_cache .ruff_cache *.egg-info
