# The two commands of the README: `make demo` and `make test`. Both create .venv if missing.
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out
# DDS discovery never leaves this host (see README, "Networking").
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MPLBACKEND := Agg

.PHONY: setup test demo typecheck clean

setup:
	@bash scripts/setup_env

test: setup
	$(PY) -m mypy
	$(PY) -m pytest -q test

demo: setup
	$(PY) scripts/reproduce_paper --out $(OUT)/paper

typecheck: setup
	$(PY) -m mypy

clean:
	rm -rf $(VENV) $(OUT) build install log .pytest_cache .mypy_cache
