# The two commands of the README: `make run` and `make test`. Each sets up .venv/ first
# (tools/setup_venv.sh: idempotent, returns at once when nothing changed).
VENV := .venv
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: run test lint setup bench clean env

setup:
	@bash tools/setup_venv.sh

run: setup
	$(VENV)/bin/xystage run --preset reference --contour star --controller afsmc

test: setup
	$(VENV)/bin/python -m pytest -q tests

lint: setup
	$(VENV)/bin/ruff check src tests bench tools

bench: setup
	$(VENV)/bin/python bench/bench_core.py

env: setup
	@bash tools/print_env.sh

clean:
	rm -rf $(VENV) build
