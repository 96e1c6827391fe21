# Two commands on a fresh machine: `make demo` (the whole simulated closed loop with a report)
# and `make test` (the test suite). Both set up the virtual environment on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
DURATION ?= 60
PROFILE ?= random_smooth
OUT ?= out/demo

.PHONY: setup test test-quick demo demo-phantom bench lint

$(VENV)/.installed: pyproject.toml deploy/setup.sh
	VENV=$(VENV) bash deploy/setup.sh

setup: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest

test-quick: $(VENV)/.installed
	$(PY) -m pytest -m "not slow and not e2e and not faults"

demo: $(VENV)/.installed
	$(VENV)/bin/tmsbot demo --duration $(DURATION) --profile $(PROFILE) --out $(OUT)

# The lab's acceptance test in simulation (docs/phantom.md): phantom head on a second robot,
# robot-to-robot calibration, a run per motion profile, tmsbot evaluate beside the truth.
demo-phantom: $(VENV)/.installed
	$(PY) -m tmsbot.sim.phantom_acceptance --duration $(DURATION) --out out/phantom

bench: $(VENV)/.installed
	for b in tests/bench/*.py; do echo "== $$b"; $(PY) $$b; done

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
