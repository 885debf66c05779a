# The two commands of the README: `make demo` (the main job) and `make test` (the whole suite).
# Both run the idempotent set-up first; nothing else needs to be installed by hand.
SHELL := /bin/bash
IN_ENV := scripts/in-env.sh

.PHONY: setup test check demo bench lint clean

setup:
	@bash scripts/setup.sh

# Every test: the unit tier in parallel, then the graph tier one at a time (scripts/test.sh; CONTRIBUTING.md).
test: setup
	@bash scripts/test.sh

# The cores alone (the unit tier without the slow tests), in a minute or two.
check: setup
	@bash scripts/test.sh --check

lint: setup
	@$(IN_ENV) ruff check .

demo: setup
	@$(IN_ENV) bash scripts/demo.sh

bench: setup
	@for b in bench/*.py; do echo "== $$b"; $(IN_ENV) python $$b || exit 1; done

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log .venv/.coto-workspace.sha256
