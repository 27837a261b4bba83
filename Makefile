# Set-up and the two main jobs. Everything installs into .venv from this repo's files.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: flight test lint bench clean

$(BIN)/sitl: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

# Main job: a full SITL flight of the embedded default scenario on the companion's own
# estimate (rendered camera, VSLAM, scale EKF; no Docker needed).
flight: $(BIN)/sitl
	$(BIN)/sitl run --scenario scenarios/hover_indoor.json --vision camera --speed 0 --out out/hover_indoor

# Tests, lint and types (what CI runs).
test: $(BIN)/sitl
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest

bench: $(BIN)/sitl
	$(BIN)/pip install -q -e '.[dev,bench]'
	$(BIN)/python -m bench --flights

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
