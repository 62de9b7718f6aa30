# The two commands: `make run` (the main job) and `make test` (the tests). Both set up .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.spinal-installed

.PHONY: run test test-slow lint bench bench-quick docs clean mutation

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	mkdir -p out
	$(BIN)/spinal run configs/finger.toml --duration 10 \
	    --telemetry out/finger.tlm --plot out/finger.png --can-log out/finger.log

# Hypothesis runs derandomized here (the `ci` profile in tests/conftest.py): one run, the same examples.
test: $(STAMP)
	$(BIN)/ruff check .
	HYPOTHESIS_PROFILE=ci $(BIN)/pytest -q

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

bench-quick: $(STAMP)
	$(BIN)/python bench/run_all.py --quick

# Mutation testing of the safety modules (bench/mutation/modules.toml), one module at a time, each mutant against
# only the tests that reach it: `make mutation` (all but those marked later), `make mutation MODULES=sequencer`.
MODULES ?=
mutation: $(STAMP)
	$(BIN)/mutmut --version >/dev/null 2>&1 || $(BIN)/pip install --quiet 'mutmut==3.8.1'
	nice -n 15 $(BIN)/python bench/mutation/run.py $(MODULES) --json build/mutation/results.json

docs: $(STAMP)
	$(BIN)/spinal config reference --out docs/config.md
	$(BIN)/python -m spinal.tools.lifecycle_doc docs/architecture.md

clean:
	rm -rf $(VENV) out build/mutation .pytest_cache .ruff_cache
