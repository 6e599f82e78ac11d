PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench clean

$(PY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,plots]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/plcd --config config/five_unit_arm.yaml --sim --run config/tasks/arm_reconfigure.yaml

test: $(STAMP)
	$(PY) -m pytest

# the quick loop while editing: every test but the slow ones (pytest -m slow runs those alone)
test-fast: $(STAMP)
	$(PY) -m pytest -m 'not slow'

bench: $(STAMP)
	@for b in tools/bench_*.py; do echo "# $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
