# Tandem: every target runs inside the virtual environment at .venv (created on first use).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONUNBUFFERED := 1

.PHONY: venv up test test-fast lint format bench experiment clean

venv: $(STAMP)

# Reinstall only when the dependency list changes.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

up: $(STAMP)
	$(PY) -m deploy.local $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

# ruff, then the architecture's import contracts (pyproject.toml [tool.importlinter]).
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(VENV)/bin/lint-imports

format: $(STAMP)
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

# The benchmarks that need nothing but this checkout. DATA_BENCHES need data and are not run by default:
# stage1.py trains (see docs/training.md), policy_train_step.py reads a recipe's episodes (`train data` first);
# run them with `make bench BENCHES='$(DATA_BENCHES)'`. The experiments (experiments/README.md) take a trained
# checkpoint (`make up` leaves one in var/checkpoints/starter), and `make experiment` runs the RL comparison.
# benchmarks/rtc.py (real-time chunking under wire delay) takes a trained checkpoint too: --checkpoint DIR.
BENCHES ?= policy_forward sim_throughput curation_screen act_latency act_load weight_sync rollout_recovery
DATA_BENCHES ?= stage1 policy_train_step

bench: $(STAMP)
	@for name in $(BENCHES); do echo "== benchmarks/$$name.py"; $(PY) benchmarks/$$name.py || exit 1; done

experiment: $(STAMP)
	$(PY) -m deploy.experiment $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
