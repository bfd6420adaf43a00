# Every target sets the virtual environment up itself when it is missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
GRID   ?= ablations/quick.yaml
ARGS   ?=
# A grid's committed runs (harness export, docs/sharing.md): imported before the grid
# runs or the report is built, so a fresh clone redoes none of them.
EXPORT ?= exports/$(basename $(notdir $(GRID)))
# Local state (MLflow sqlite store, artifacts, checkpoints, caches) lives here unless
# MLFLOW_TRACKING_URI names a tracking server.
export HARNESS_HOME ?= $(CURDIR)/runs

.PHONY: install test test-fast lint ablations report ui bench clean
# Recipes are not echoed (the harness's own lines are the output); `make -n TARGET` still
# prints what TARGET would run.
.SILENT:

$(STAMP): pyproject.toml
	echo "installing into $(VENV): torch, then the harness with its dev tools (1-2 min)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and exactly: it resolves to the local CPU wheel where there is one.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q $(ARGS)

# The pure tests only (each slow test file or test carries pytest.mark.slow): under 2 minutes.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# The report is written even when some run failed (it lists them); the exit code is the
# grid's. A grid refused before it ran (exit 2: a missing or bad GRID, bad ARGS) builds no
# report: its error is the one line printed.
ablations: $(STAMP)
	if [ -f "$(EXPORT)/manifest.json" ]; then $(VENV)/bin/harness import "$(EXPORT)" || exit $$?; fi
	$(VENV)/bin/harness grid $(GRID) $(ARGS); status=$$?; \
	if [ $$status -eq 2 ]; then exit 2; fi; \
	$(VENV)/bin/harness report $(GRID); report=$$?; \
	if [ $$status -ne 0 ]; then exit $$status; fi; exit $$report

report: $(STAMP)
	if [ -f "$(EXPORT)/manifest.json" ]; then $(VENV)/bin/harness import "$(EXPORT)" || exit $$?; fi
	$(VENV)/bin/harness report $(GRID)

ui: $(STAMP)
	$(VENV)/bin/harness ui

# Benchmarks measure against stable-baselines3 too: the optional `peers` extra.
bench: $(STAMP)
	$(PY) -m pip install -q -e '.[peers]'
	for b in benchmarks/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
