# Everything a fresh machine needs goes through these targets: they create .venv
# with the project, every optional extra (all) and the test tools, then run.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[all,test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/wamqp demo --out out/demo

test: $(STAMP)
	$(BIN)/ruff check wamqp services tools tests examples
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python tools/bench_tick.py

clean:
	rm -rf $(VENV) out .pytest_cache

experiments: $(STAMP)
	$(BIN)/python tools/experiments.py --out docs/figures
