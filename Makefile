# `make test` and `make run` create .venv if missing and install the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# The CPU wheel; pip finds it on local disk. Installed first so that nothing resolves another build.
TORCH_SPEC := torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: test run lint bench clean

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet -e ".[test]" "$(TORCH_SPEC)"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

run: $(STAMP)
	$(PY) train.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/bench_analytic.py
	$(PY) benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
