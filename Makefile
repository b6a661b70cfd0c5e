# make demo: set up .venv and run the main job end to end on the built-in defaults.
# make test: set up .venv if needed and run the whole test suite (make test-fast: the quick tier).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-dev
DEMO_STAMP := $(VENV)/.installed-train

.PHONY: demo test test-fast bench pi-check clean

# The demo needs the simulator and the learner (the train extra); the tests need everything (dev).
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip uv
	$(BIN)/uv pip install --python $(BIN)/python --quiet --compile-bytecode -e ".[dev]"
	touch $@ $(DEMO_STAMP)

$(DEMO_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip uv
	$(BIN)/uv pip install --python $(BIN)/python --quiet --compile-bytecode -e ".[train]"
	touch $@

demo: $(DEMO_STAMP)
	$(BIN)/python -m agent.demo

test: $(STAMP)
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

bench: $(STAMP)
	$(BIN)/python bench/sim_throughput.py
	$(BIN)/python bench/fit_world.py
	$(BIN)/python bench/learner_throughput.py
	$(BIN)/python bench/zenoh_loop.py
	$(BIN)/python bench/runtime_latency.py
	$(BIN)/python bench/learning_curve.py
	$(BIN)/python bench/cpu_wakeup.py
	$(BIN)/python bench/inbox_handover.py
	$(BIN)/python bench/engines.py
	$(BIN)/python bench/sitl.py
	$(BIN)/python bench/busy_machine.py

# The robot's install on arm64 Debian bookworm under qemu (root; builds its root once, then reuses it).
pi-check: $(STAMP)
	bash scripts/pi-check.sh

clean:
	rm -rf $(VENV) runs/demo
