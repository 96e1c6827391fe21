# Two commands on a fresh machine: `make demo` (the whole simulated closed loop with a report)
# and `make test` (the test suite). Both set up the virtual environment on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
DURATION ?= 60
PROFILE ?= random_smooth
OUT ?= out/demo

.PHONY: setup test test-quick demo bench lint

$(VENV)/.installed: pyproject.toml deploy/setup.sh
	VENV=$(VENV) bash deploy/setup.sh

setup: $(VENV)/.installed

test: $(VENV)/.installed
	$(PY) -m pytest

test-quick: $(VENV)/.installed
	$(PY) -m pytest -m "not slow and not e2e and not faults"

demo: $(VENV)/.installed
	$(VENV)/bin/tmsbot demo --duration $(DURATION) --profile $(PROFILE) --out $(OUT)

bench: $(VENV)/.installed
	for b in tests/bench/*.py; do echo "== $$b"; $(PY) $$b; done

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
