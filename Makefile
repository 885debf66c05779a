# The two commands of the README: `make demo` (the main job) and `make test` (the whole suite).
# Both run the idempotent set-up first; nothing else needs to be installed by hand.
SHELL := /bin/bash
IN_ENV := scripts/in-env.sh

.PHONY: setup test demo bench lint clean

setup:
	@bash scripts/setup.sh

test: setup
	@$(IN_ENV) python -m pytest

lint: setup
	@$(IN_ENV) ruff check .

demo: setup
	@$(IN_ENV) bash scripts/demo.sh

bench: setup
	@for b in bench/*.py; do echo "== $$b"; $(IN_ENV) python $$b || exit 1; done

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log .venv/.coto-workspace.sha256
