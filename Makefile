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
	@export ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$((1 + $$$$ % 101))}; \
	$(PY) scripts/demo --out $(OUT)

typecheck: setup
	$(PY) -m mypy

clean:
	rm -rf $(VENV) $(OUT) build install log .pytest_cache .mypy_cache
