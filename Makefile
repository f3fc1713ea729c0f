# The two set-up commands of the README. Both are idempotent: the first run on a
# fresh machine installs everything (scripts/setup.sh), later runs only check.
.PHONY: serve test lint setup

setup:
	bash scripts/setup.sh

serve: setup
	.venv/bin/tcsr serve

test: setup
	.venv/bin/ruff check .
	.venv/bin/lint-imports
	cd web && npm run --silent lint
	.venv/bin/python -m pytest $(PYTEST_ARGS)

lint: setup
	.venv/bin/ruff check .
	.venv/bin/lint-imports
	cd web && npm run --silent lint
