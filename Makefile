# Two commands do all the set-up: `make run` (the service on the embedded weights) and `make test`.
# Every Python package comes from requirements/*.lock (exact versions + hashes); `make lock` refreshes it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# torch==2.13.0+cpu is on PyTorch's CPU index, not PyPI; scripts/install_locked takes it from a local wheel when pip
# has one, else from here (short timeout), and everything else from PyPI.
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
INSTALL := TORCH_INDEX=$(TORCH_INDEX) PYTHON=$(PYTHON) bash scripts/install_locked $(VENV)
RUN_STAMP := $(VENV)/.installed-runtime
STAMP := $(VENV)/.installed

.PHONY: run test lint proto lock clean venv runtime-venv

# `make run` needs only the runtime (requirements/cpu.lock, ~1 GB less than the dev lock's test tools).
$(RUN_STAMP): pyproject.toml client/pyproject.toml requirements/cpu.lock requirements/build.lock
	$(INSTALL) requirements/build.lock requirements/cpu.lock
	# The project and its client (client/: the gRPC stubs): no dependency resolution, no build environment fetched.
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e ./client -e .
	$(BIN)/pip check
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP) requirements/dev.lock
	$(INSTALL) requirements/build.lock requirements/dev.lock
	$(BIN)/pip check
	touch $(STAMP)

runtime-venv: $(RUN_STAMP)

venv: $(STAMP)

run: $(RUN_STAMP)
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
