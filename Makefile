# Two entry points, each creating the virtual environment when it is missing:
#   make demo   set up and run the main job (the default study)
#   make test   set up and run the tests (lint, pytest, notebooks)
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench validate clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU torch first, from the wheel on disk, so pytorch-kinematics does not pull a CUDA build
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[experiments,test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m experiments default

# No persistent compilation cache for the tests: each worker compiles its own programs (the
# caches' own behaviour is tested in tests/hecal/test_hecal_programs.py). No rerun of any kind: a
# worker that dies fails the run, so a crash is seen, never hidden.
test: $(STAMP)
	$(BIN)/ruff check robocal hecal dynid experiments benchmarks validation tests
	$(BIN)/python -m pytest -q -n 2 --durations=20 tests --nbmake notebooks

lint: $(STAMP)
	$(BIN)/ruff check robocal hecal dynid experiments benchmarks validation tests
	$(BIN)/ruff format --check robocal hecal dynid experiments benchmarks validation tests

bench: $(STAMP)
	$(BIN)/python -m benchmarks all

# minutes each; the real-data ones need ../shared/data or the fetched cache
validate: $(STAMP)
	$(BIN)/python -m validation all

clean:
	rm -rf $(VENV)
