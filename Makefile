# The two commands of the README: `make demo` (main job) and `make test` (test suite).
# Each creates .venv if missing; torch==2.13.0 comes first so the CPU build on this machine's disk is used.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WORK ?= work

.PHONY: demo test lint clean

$(PY):
	python3 -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium)  # browser tests
	command -v initdb >/dev/null || ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || \
		(apt-get update -qq && apt-get install -y -qq postgresql)  # the cluster-storage tests' database
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/talon demo --workdir $(WORK)

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadgroup --no-loadscope-reorder  # two workers, the longest groups first (tests/conftest.py)

lint: $(STAMP)
	$(VENV)/bin/ruff check talon tests benchmarks ray_jobs

clean:
	rm -rf $(WORK)
