# `make test` and `make run` create .venv if missing and install the project into it.
# Variables (override on the command line, e.g. `make test TORCH_INDEX=https://download.pytorch.org/whl/cpu`):
#   PYTHON       interpreter that creates .venv
#   TORCH_SPEC   the torch requirement; installed first, on its own, so nothing resolves another build
#   TORCH_INDEX  package index for that first torch install only (pip --index-url); empty: pip's default
#   PIP_ARGS     extra options for every pip install below (e.g. --no-index --find-links DIR)
#   SWEEP_OUT    folder of `make sweep` (default sweeps/suite); SWEEP_ARGS: more sweep options
PYTHON ?= python3
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX ?=
PIP_ARGS ?=
SWEEP_OUT ?= sweeps/suite
SWEEP_ARGS ?=
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_INDEX_ARG := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))

.PHONY: test run lint bench docs figures clean sweep test-benchmarl test-rllib test-agilerl \
	benchmark-marl

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet $(PIP_ARGS) $(TORCH_INDEX_ARG) "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet $(PIP_ARGS) -e ".[test,docs]" "$(TORCH_SPEC)"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q -n 2

# RLlib 2.60 pins gymnasium==1.2.2 (the main venv has 1.4): it gets a venv of its own, pinned by
# constraints/rllib.txt; the project's range gymnasium>=1.2.2,<1.5 installs in both.
RLLIB_VENV := .venv-rllib
RLLIB_PY := $(RLLIB_VENV)/bin/python
RLLIB_STAMP := $(RLLIB_VENV)/.installed

$(RLLIB_STAMP): pyproject.toml Makefile constraints/rllib.txt
	test -x $(RLLIB_PY) || $(PYTHON) -m venv $(RLLIB_VENV)
	$(RLLIB_PY) -m pip install --quiet $(PIP_ARGS) $(TORCH_INDEX_ARG) "$(TORCH_SPEC)"
	$(RLLIB_PY) -m pip install --quiet $(PIP_ARGS) -c constraints/rllib.txt -e ".[test]" \
		"ray[rllib]==2.60.1"
	touch $(RLLIB_STAMP)

# The RLlib trainer's tests, the exact score of a module it trained (tests/rllib_score.py), and
# the env's own tests under gymnasium 1.2.2.
test-rllib: $(RLLIB_STAMP)
	$(RLLIB_PY) -m pytest -q -p no:cacheprovider tests/test_rllib.py tests/rllib_score.py \
		tests/test_adversary_env.py tests/test_env.py -m "rllib or not slow"

run: $(STAMP)
	$(PY) train.py

# The whole scenario suite, 5 seeds, on a local Ray (re-run to continue; docs/sweeps.md).
sweep: $(STAMP)
	$(VENV)/bin/fence-patrol sweep --scenarios all --seeds 0,1,2,3,4 --out $(SWEEP_OUT) $(SWEEP_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) benchmarks/bench_analytic.py
	$(PY) benchmarks/bench_sim.py

# The documentation site, warnings as errors, into site/ (ignored by git).
docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict --site-dir site

# Regenerate docs/img (the report, validation and env figures, and a default training run's).
figures: $(STAMP)
	$(PY) tools/make_figures.py

# BenchMARL 1.5.2 needs torchrl < 0.12 (the main venv has 0.15): its own venv, torch first.
BENCHMARL_VENV := .venv-benchmarl
BENCHMARL_PY := $(BENCHMARL_VENV)/bin/python
BENCHMARL_STAMP := $(BENCHMARL_VENV)/.installed

$(BENCHMARL_STAMP): pyproject.toml Makefile constraints/benchmarl.txt
	test -x $(BENCHMARL_PY) || $(PYTHON) -m venv $(BENCHMARL_VENV)
	$(BENCHMARL_PY) -m pip install --quiet $(PIP_ARGS) $(TORCH_INDEX_ARG) "$(TORCH_SPEC)"
	$(BENCHMARL_PY) -m pip install --quiet $(PIP_ARGS) -c constraints/benchmarl.txt benchmarl pytest -e .
	touch $(BENCHMARL_STAMP)

test-benchmarl: $(BENCHMARL_STAMP)
	$(BENCHMARL_PY) -m pytest -q -p no:cacheprovider tests/benchmarl_task.py tests/benchmarl_score.py

# BenchMARL's MAPPO, IPPO, IQL, VDN and QMIX on the coupled suite, every final policy scored
# exactly (docs/benchmark.md); re-run to continue. MARL_ARGS: more options (--frames, --seeds).
MARL_OUT ?= benchmarks/results/marl
MARL_ARGS ?=
benchmark-marl: $(BENCHMARL_STAMP)
	$(BENCHMARL_PY) benchmarks/benchmark_marl.py --out $(MARL_OUT) $(MARL_ARGS)

# AgileRL 2.58 needs pettingzoo < 1.27 (the main venv has 1.27) and tensordict 0.13: its own
# venv, torch first. It imports peft (an LLM extra of its) at import time: named here.
AGILERL_VENV := .venv-agilerl
AGILERL_PY := $(AGILERL_VENV)/bin/python
AGILERL_STAMP := $(AGILERL_VENV)/.installed

$(AGILERL_STAMP): pyproject.toml Makefile constraints/agilerl.txt
	test -x $(AGILERL_PY) || $(PYTHON) -m venv $(AGILERL_VENV)
	$(AGILERL_PY) -m pip install --quiet $(PIP_ARGS) $(TORCH_INDEX_ARG) "$(TORCH_SPEC)"
	$(AGILERL_PY) -m pip install --quiet $(PIP_ARGS) -c constraints/agilerl.txt -e . pytest \
		agilerl peft
	touch $(AGILERL_STAMP)

# AgileRL's IPPO recipe, the exact score of what it trained (tests/agilerl_score.py), and the
# env's own tests under PettingZoo 1.26.
test-agilerl: $(AGILERL_STAMP)
	$(AGILERL_PY) -m pytest -q -p no:cacheprovider tests/agilerl_task.py tests/agilerl_score.py \
		tests/test_adversary_env.py tests/test_env.py -m "not slow"

clean:
	rm -rf $(VENV) $(BENCHMARL_VENV) $(RLLIB_VENV) $(AGILERL_VENV) build site *.egg-info .pytest_cache \
		.mypy_cache .ruff_cache
