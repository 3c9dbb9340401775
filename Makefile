# Two commands: `make demo` runs the main job, `make test` lints and tests.
# Each creates .venv when missing and installs the project (a no-op when up to date).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install lint clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	@# setuptools' "Editable installation" note is information only (a meta-path-finder install)
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/python -m pip install --quiet -e ".[dev,dask]"
	$(BIN)/python -m ccb.warmup  # compile the numba kernels now, not in the first command
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/ccb assemble swivel_chair --trials 1 --seed 0 --record demo/assembly.html --json demo/assembly.json
	@$(BIN)/python -c "import json; t = json.load(open('demo/assembly.json'))['trials'][0]; \
	print('demo: swivel_chair (seed 0)', 'assembled' if t['success'] else 'FAILED: %s' % t['failure'], \
	'in %.1f s wall, %.1f s simulated' % (t['execution_s'], t['sim_s']))"
	@echo "recording: demo/assembly.html (self-contained, opens offline in a browser)"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: $(STAMP) lint
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) demo .pytest_cache
