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

# No persistent XLA compilation cache for the tests: on jaxlib 0.9.2 a cache write occasionally
# aborts a worker (Fatal Python error in compilation_cache.put_executable_and_time, seen twice
# in two full runs), which fails the run; compiling in each process costs minutes, not a crash.
# A worker also died once without the cache, inside XLA, in a test that passes on its own. A test
# whose worker dies is run once more in a fresh worker (pytest-rerunfailures' crash recovery;
# the summary counts it as "rerun"); --only-rerun matches no error text, so a test that fails
# by itself (an assertion, an exception) is never rerun.
test: $(STAMP)
	$(BIN)/ruff check hecal dynid experiments benchmarks validation tests
	$(BIN)/python -m pytest -q -n 2 --durations=20 --reruns 1 \
		--only-rerun "a worker crash, never a test's own error" tests --nbmake notebooks

lint: $(STAMP)
	$(BIN)/ruff check hecal dynid experiments benchmarks validation tests
	$(BIN)/ruff format --check hecal dynid experiments benchmarks validation tests

bench: $(STAMP)
	$(BIN)/python -m benchmarks all

# minutes each; the real-data ones need ../shared/data or the fetched cache
validate: $(STAMP)
	$(BIN)/python -m validation all

clean:
	rm -rf $(VENV)
