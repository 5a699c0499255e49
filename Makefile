# cablesim developer commands. Everything runs inside .venv, created on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install warmup test lint demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/cablesim warmup  # the kernel cache: the first live session starts warm
	touch $(STAMP)

warmup: $(STAMP)  # again after editing a kernel's source (live then starts warm)
	$(BIN)/cablesim warmup

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP) lint
	$(BIN)/python -m pytest

demo: $(STAMP)
	$(BIN)/cablesim demo

bench: $(STAMP)
	$(BIN)/python tools/bench_cdpr.py
	$(BIN)/python -m tools.latency_bench
	$(BIN)/python -m tools.tension_bench --start 0 --seconds 210
	$(BIN)/python -m tools.replay_bench  # x real time per drive, replay --speed max --out
	$(BIN)/python -m tools.payload_bench --start 0 --seconds 210

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .hypothesis
