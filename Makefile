PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench lock docs clean

$(PY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

LOCK := requirements.lock
TOOLS := .venv-tools
WORKERS ?= auto

# the pinned versions, each checked against its hash; then the project itself, without deps
$(STAMP): $(PY) pyproject.toml $(LOCK)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --require-hashes -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps -e .
	@touch $(STAMP)

# refresh the pins (and their hashes) from pyproject.toml's ranges; pip-tools lives apart from .venv
lock:
	@test -x $(TOOLS)/bin/pip-compile || { $(PYTHON) -m venv $(TOOLS) && $(TOOLS)/bin/pip install --quiet pip-tools; }
	$(TOOLS)/bin/pip-compile --quiet --generate-hashes --extra dev --extra plots --extra live --extra docs --strip-extras --allow-unsafe --no-emit-index-url --no-emit-find-links \
		--output-file $(LOCK) pyproject.toml

demo: $(STAMP)
	$(VENV)/bin/plcd --config config/five_unit_arm.yaml --sim --run config/tasks/arm_reconfigure.yaml

test: $(STAMP)
	$(PY) -m pytest -n $(WORKERS) --dist loadgroup

# the quick loop while editing: every test but the slow ones (pytest -m slow runs those alone)
test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow" -n $(WORKERS) --dist loadgroup

# the docs site in site/ (mkdocs-material); --strict: a broken link or anchor, or a page not in the nav, fails it
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --site-dir site

bench: $(STAMP)
	@for b in tools/bench_*.py; do echo "# $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(TOOLS) build site *.egg-info
