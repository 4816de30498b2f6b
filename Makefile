# The two commands: `make demo` (install everything, run the demo) and `make test`.
SHELL := /bin/bash
VENV  ?= .venv
BIN   := $(VENV)/bin

# The demo, in one place: the simulator + 3 escort processes with the shipped policy, lockstep,
# recorded to MCAP; escort-launch prints the episode table and metrics, escort-replay info
# recomputes them from the recorded poses.
DEMO_POLICY ?= models/escorts3_obs50.pt
DEMO_MCAP ?= runs/demo.mcap
DEMO_CMD ?= mkdir -p runs && $(BIN)/escort-launch --escorts 3 --obstacles 50 --episodes 5 --seed 1 \
	--localhost --policy $(DEMO_POLICY) --record $(DEMO_MCAP) && $(BIN)/escort-replay info $(DEMO_MCAP)

# Benchmarks (bench/): the simulator throughput benchmark (see bench/README.md for the others).
BENCH_SCRIPT ?= bench/sim_throughput.py
BENCH_CMD ?= $(BIN)/python $(BENCH_SCRIPT)

export VENV

.PHONY: setup demo demo-only test bench clean help

help:
	@echo "make setup  - create/update $(VENV) (./setup.sh)"
	@echo "make demo   - setup, then: $(DEMO_CMD)"
	@echo "make test   - setup, then scripts/run_tests.sh (pytest; ARGS='...' passes options)"
	@echo "make bench  - setup, then: $(BENCH_CMD)"

setup:
	./setup.sh

demo: setup
	$(DEMO_CMD)

# The demo without the install step (the Docker image's default command).
demo-only:
	$(DEMO_CMD)

test: setup
	scripts/run_tests.sh $(ARGS)

bench: setup
	@test -f $(BENCH_SCRIPT) || { echo "make bench: $(BENCH_SCRIPT) not found (benchmarks not landed yet)" >&2; exit 1; }
	$(BENCH_CMD)

clean:
	rm -rf .pytest_cache .hypothesis build *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -print -exec rm -rf {} +
