# Quick start: `make demo` and `make test` each set up what they need in .venv/ first.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
# The demo runs the simulator, the depth segmenter, the rules planner and the emulated arm
# (the real pymycobot driver on the firmware emulator): no torch, no camera SDK.
DEMO_EXTRAS ?= mycobot,sim
TEST_EXTRAS ?= realsense,mycobot,sim,plot,viz,ui,fastsam,dev

.PHONY: demo test lint typecheck system-deps clean

# Each stamp records one install; the test set is a superset of the demo's.
$(VENV)/.demo-deps: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[$(DEMO_EXTRAS)]"
	touch $@

$(VENV)/.test-deps: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[$(TEST_EXTRAS)]"
	touch $@ $(VENV)/.demo-deps

# The closed loop on the simulated workspace: the person builds "2+3=", the robot places the
# "5"; then "4-6=" with no minus sign among the candidates, where the robot must wait.
demo: $(VENV)/.demo-deps
	$(BIN)/assistd run --config configs/sim.toml --max-events 4

# Debian packages some tests use: chromium (the HTML report, seen headless) and systemd
# (systemd-analyze verify on the unit file). Installed with apt when missing and run as
# root; otherwise this says what to install, and those tests skip (outside CI) saying why.
system-deps:
	@missing=""; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	command -v systemd-analyze >/dev/null || missing="$$missing systemd"; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing$$missing (apt)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	else \
	  echo "note: not root: install$$missing from Debian (sudo apt-get install$$missing) for the tests that use them"; \
	fi

lint: $(VENV)/.test-deps
	$(BIN)/ruff check assistd tests tools
	$(BIN)/ruff format --check assistd tests tools
	$(BIN)/lint-imports

typecheck: $(VENV)/.test-deps
	$(BIN)/mypy assistd

test: system-deps lint typecheck
	$(BIN)/pytest -q

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .import_linter_cache
