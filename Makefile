# One front door for checks; CI (.ci/run) runs the same test command.
PY ?= .venv/bin/python

.PHONY: install test test-all bench lint type
install:
	python3 -m venv .venv
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e ".[test]"

# The fast subset (~3.5 min on 2 busy cores, 2026-12-19; README "the tests"); test-all is everything
# (~6 min), what CI runs.
test:
	$(PY) -m pytest -m "not slow"

test-all:
	$(PY) -m pytest

bench:
	$(PY) scripts/bench_env.py
	$(PY) scripts/bench_train.py

# ruff's configuration is in pyproject.toml (line length 120; .ci/run runs the same check).
lint:
	$(PY) -m ruff check .

# mypy on the package (configuration in pyproject.toml; .ci/run runs the same check).
type:
	$(PY) -m mypy
