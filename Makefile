# The workspace's commands. `make demo` and `make test` set everything up first when needed.
SHELL := /bin/bash
ENV := source env.sh &&

.PHONY: setup demo test lint bench mutation clean

setup:
	bash scripts/setup_workspace.sh

# The paper's tuning, then the same with the margins an engineer would commission as
# constraints (the unconstrained one ends at 24 deg on X: README "What make demo does").
demo: setup
	$(ENV) xy_tune online --fast
	$(ENV) xy_tune online --fast --min-gain-margin 6 --min-phase-margin 30

# `-n auto` is one pytest-xdist worker per CPU and one more (test/conftest.py): the graph tests
# wait on DDS discovery and process start-ups, which the extra worker fills. Each worker gets its
# own ROS domain (test/conftest.py).
test: setup
	$(ENV) python -m pytest -n auto test

lint: setup
	$(ENV) python -m flake8 src test scripts

# Prints its own wall time at the end (issue 30: within 10 minutes on a 2-core machine).
bench: setup
	@started=$$(date +%s); \
	$(ENV) python -m pip install --quiet --disable-pip-version-check -r requirements-bench.txt && \
	python scripts/bench_axis.py && python scripts/run_benchmarks.py && \
	echo "make bench: $$(( $$(date +%s) - started )) s of wall time (setup excluded)"

# Mutation testing of the pure cores (mutmut, on a copy in /tmp; not part of `make test` or CI):
# prints the per-core kill rates and writes docs/mutation.md.
mutation: setup
	$(ENV) python -m pip install --quiet --disable-pip-version-check -r requirements-bench.txt
	$(ENV) python scripts/mutation.py

clean:
	rm -rf build install log
