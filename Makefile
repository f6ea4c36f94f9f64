# The two quick-start commands: `make run` and `make test`. Both create .venv and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PACKAGES := autopilot_bridge sitl scenarios vehicle_model mavlink_wire

# The tests start some 300 Python processes (servers, autopilots, mirrors, runners): each would compile
# the project's 27 000 lines again where the environment forbids the bytecode cache, as this machine's
# does (PYTHONDONTWRITEBYTECODE=1). Python may keep it here; `test` also compiles it once up front.
# pip then need not compile every installed file (--no-compile: about 45 of its 80 s here): what
# is imported is compiled once, on its first import.
unexport PYTHONDONTWRITEBYTECODE
PIP := $(BIN)/python -m pip install --quiet --no-compile

.PHONY: run test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(PIP) -e '.[test]'
	$(PIP) --no-deps 'mavproxy==1.8.75' 'pyserial>=3.5,<4'
	touch $@

$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(PIP) -e '.[dashboard]'
	touch $@

$(VENV)/.installed-bench: pyproject.toml | $(BIN)/python
	$(PIP) -e '.[test,bench]'
	touch $@

run: $(VENV)/.installed-run
	$(BIN)/tethersim up

lint: $(VENV)/.installed-test
	$(BIN)/ruff check .

# The physics kernels compile on two processes, then the autopilot's (beside them, a third process
# slowed the physics kernels by 25 s: 92 s against 67 + 8 one after the other).
test: $(VENV)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/python -m compileall -q $(PACKAGES) tests
	$(BIN)/python -m sitl.warm_kernels
	$(BIN)/python -m autopilot_bridge.warm_up
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not serial" --durations=15
	$(BIN)/python -m pytest -m serial --durations=5

bench: $(VENV)/.installed-bench
	$(BIN)/python benchmarks/tether_step.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
