# The two Quickstart commands: `make demo` and `make test`.
.PHONY: setup demo test

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/cospeech demo --out demo_out

test: setup
	.venv/bin/python -m pytest
