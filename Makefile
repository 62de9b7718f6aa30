# The two commands: `make run` (the main job) and `make test` (the tests). Both set up .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.spinal-installed

.PHONY: run test test-slow lint bench bench-quick docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	mkdir -p out
	$(BIN)/spinal run configs/finger.toml --duration 10 \
	    --telemetry out/finger.tlm --plot out/finger.png --can-log out/finger.log

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

bench-quick: $(STAMP)
	$(BIN)/python bench/run_all.py --quick

docs: $(STAMP)
	$(BIN)/spinal config reference --out docs/config.md
	$(BIN)/python -m spinal.tools.lifecycle_doc docs/architecture.md

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
