# Two commands do all the set-up: `make run` (the service on the embedded weights) and `make test`.
# Every Python package comes from requirements/*.lock (exact versions + hashes); `make lock` refreshes it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_LOCKED := $(BIN)/pip install --quiet --require-hashes --no-deps --only-binary :all:

.PHONY: run test lint proto lock clean venv

$(STAMP): pyproject.toml requirements/dev.lock requirements/build.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP_LOCKED) -r requirements/build.lock -r requirements/dev.lock
	# The project itself: no dependency resolution, no build environment fetched from the index.
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/pip check
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/fishdreamer serve

test: $(STAMP)
	bash scripts/ci_system_deps
	bash scripts/check_disk
	$(MAKE) --no-print-directory lint
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

proto: $(STAMP)
	$(BIN)/python scripts/gen_proto

lock:
	bash scripts/lock

clean:
	rm -rf $(VENV) .venv-lock out .pytest_cache .ruff_cache
