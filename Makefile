# yolo_store: `make demo` runs the whole pipeline on recorded data, `make test` runs all tests.
# `make test-unit`, `test-db`, `test-ros` and `test-e2e` run one tier each (test/conftest.py says
# which tests are in which); test-unit (under a minute) leaves out the unit tests marked slow.
SHELL := /bin/bash
ENV := source .build/setup.bash
DATA ?= ../shared/data/tum_fr1_desk

.PHONY: setup test test-unit test-db test-ros test-e2e bench demo clean

setup:
	@mkdir -p .build && flock .build/.setup.lock bash tools/setup.sh

test: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider

test-unit: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider -m "unit and not slow"

test-db: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider -m db

test-ros: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider -m ros

test-e2e: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider -m e2e

bench: setup
	@$(ENV) && for b in bench/bench_*.py; do python3 "$$b" || exit 1; done

demo: setup
	@$(ENV) && bash tools/demo.sh "$(DATA)"

clean:
	rm -rf .build demo_out
