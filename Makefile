# yolo_store: `make demo` runs the whole pipeline on recorded data, `make test` runs all tests.
SHELL := /bin/bash
ENV := source .build/setup.bash
DATA ?= ../shared/data/tum_fr1_desk

.PHONY: setup test bench demo clean

setup:
	@mkdir -p .build && flock .build/.setup.lock bash tools/setup.sh

test: setup
	@$(ENV) && python3 -m pytest test -q -p no:cacheprovider

bench: setup
	@$(ENV) && for b in bench/bench_*.py; do python3 "$$b" || exit 1; done

demo: setup
	@$(ENV) && bash tools/demo.sh "$(DATA)"

clean:
	rm -rf .build demo_out
