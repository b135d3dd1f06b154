# posecli developer tasks. `make test` installs the test dependencies and runs every check.
PYTHON ?= python3
PIP = $(PYTHON) -m pip

.PHONY: install test test-deps lint pytest bench

install:
	$(PIP) install .

test-deps:
	$(PIP) install -q -e '.[test]'
	npm ci --prefix tests/node --no-audit --no-fund --loglevel=error

lint:
	$(PYTHON) -m ruff check .

pytest:
	$(PYTHON) -m pytest -q

test: test-deps lint pytest

bench:
	$(PYTHON) benchmarks/forward.py --quick
