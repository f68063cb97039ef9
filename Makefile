# Two commands do everything on a fresh machine:
#   make run    set-up, then the main job (short RMARL + MADDPG training and their robustness table)
#   make test   set-up, then the test suite (the long end-to-end checks are `make test-slow`)
# CI (.ci/run) runs `make test`, `make lint` and the other test targets below.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup run test test-slow test-kernels test-newest test-waterworld ci lint

setup:
	./scripts/setup.sh

run: setup
	$(PY) -m sb3_rmarl.zoo.demo

test: setup
	$(PY) -m pytest -q

# training to a learning signal, whole zoo grids, signals, crashes and the Ray backend
test-slow: setup
	$(PY) -m pytest -q -m slow

# the numeric-equivalence tests under the CPU kernel sets other than this machine's own
test-kernels: setup
	PY=$(PY) ./scripts/test_kernels.sh

# a fresh venv from pyproject.toml alone (newest allowed releases), the wheel installed, the fast tests
test-newest:
	./scripts/test_newest_deps.sh

# waterworld, which only PettingZoo 1.25 has: a copy of the venv with that release, tests/test_waterworld.py in it
test-waterworld: setup
	VENV=$(VENV) ./scripts/test_waterworld.sh

ci: test test-slow test-kernels test-newest test-waterworld

# style, formatting and the layer contract (scripts/check_layers.py: layers, no cycles, no dodging imports)
lint: setup
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check . && $(PY) scripts/check_layers.py

# Optional: a separate venv with BenchMARL + VMAS for benchmarks/peers_benchmarl.py (the project venv is untouched)
benchmarl-venv:
	./scripts/setup_benchmarl.sh
