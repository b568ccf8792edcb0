# Two entry points: `make demo` (the main job) and `make test` (the suite).
# Both create .venv on first use; later runs are a fast no-op set-up.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PIP_FLAGS := -q --disable-pip-version-check
PYTEST_ARGS ?=
# Two pytest workers, one per core; each test file stays on one worker (its fixtures are built once).
TEST_WORKERS ?= -n 2 --dist loadfile

.PHONY: demo test test-fast venv clean

$(STAMP): requirements.txt requirements-test.txt constraints.txt setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install $(PIP_FLAGS) -r requirements.txt -r requirements-test.txt -c constraints.txt
	$(PY) -m pip install $(PIP_FLAGS) --no-deps --no-build-isolation -e .
	$(PY) -m sginit_ros.backend.ba_kernels  # numba compiles the BA core into its cache, once per install
	$(PY) -m sginit_ros.geometry.flow_kernels  # and the update operator's kernels
	touch $@

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sginit demo

test: $(STAMP)
	$(PY) -m pytest $(TEST_WORKERS) $(PYTEST_ARGS)

# Everything but the tests marked slow.
test-fast: $(STAMP)
	$(PY) -m pytest $(TEST_WORKERS) -m "not slow" $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
