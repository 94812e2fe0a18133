# One-command set-up: every target creates .venv and installs stickjax (with dev/plot extras)
# when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stickjax-installed

.PHONY: demo test test-slow lint bench calibrate clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,plot]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/stickjax simulate configs/fti_forward.toml --out results/fti_forward
	$(VENV)/bin/stickjax simulate configs/fti_sideward.toml --out results/fti_sideward

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check stickjax fitting tests benchmarks
	$(VENV)/bin/ruff format --check stickjax fitting tests benchmarks
	$(VENV)/bin/pyright

bench: $(STAMP)
	$(PY) benchmarks/solvers.py --out benchmarks/results/solvers_cpu.json

calibrate: $(STAMP)
	$(PY) fitting/calibrate_fe.py

clean:
	rm -rf results .pytest_cache
