# Two commands for users: `make demo` and `make test`. Both install first when needed.
# `make install` is idempotent: it re-runs pip only when the dependency files change, and colcon
# only when a package changes.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip --disable-pip-version-check
INSTALLED := $(VENV)/.installed
BUILT := ros_ws/install/.built
ROS_SOURCES := $(shell find ros_ws/src -type f -not -path '*/__pycache__/*' 2>/dev/null)

# Keep DDS on this machine: loopback discovery, shared memory for large images.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE := $(CURDIR)/egomocap/config/fastdds_localhost_shm.xml

.PHONY: install demo test test-fast test-under-load clean

BODY_MODEL := $(VENV)/.body_model

install: $(INSTALLED) $(BODY_MODEL) $(BUILT)

# One line per step; each step's full output goes to a log that is printed only when the step fails.
INSTALL_LOG := $(VENV)/install.log
$(INSTALLED): constraints.txt pyproject.toml
	@test -x $(BIN)/python || { echo "install: venv $(VENV) ($$($(PYTHON) --version))"; $(PYTHON) -m venv $(VENV); }
	@echo "install: Python packages (pip, pinned by constraints.txt; log: $(INSTALL_LOG))"
	@{ $(PIP) install -c constraints.txt pip setuptools && $(PIP) install -c constraints.txt -e '.[dev,render,train]'; } \
		>$(INSTALL_LOG) 2>&1 || { tail -n 30 $(INSTALL_LOG); echo "install: pip failed (whole log: $(INSTALL_LOG))"; exit 1; }
	@touch $@

$(BUILT): $(INSTALLED) $(ROS_SOURCES)
	@echo "install: ROS workspace (colcon build of ros_ws)"
	@cd ros_ws && ../$(BIN)/colcon build --event-handlers console_cohesion- summary- status- >/dev/null 2>&1 \
		|| { cat log/latest_build/*/stderr.log; echo "install: colcon build failed (logs: ros_ws/log/latest_build)"; exit 1; }
	@touch $@
	@echo "install: done"

# The renderer's body model is built once per machine into the user cache (about a minute, 49 MB
# kept), and its rasteriser compiled, so that the first render does not pay for either.
$(BODY_MODEL): $(INSTALLED)
	@echo "install: body model for the renderer (anny, built once into ~/.cache/egomocap/anny)"
	@$(BIN)/python -m egomocap.render.anny_body >$(INSTALL_LOG) 2>&1 \
		|| { tail -n 30 $(INSTALL_LOG); echo "install: body model build failed (whole log: $(INSTALL_LOG))"; exit 1; }
	@touch $@

# The demo's own output folder is replaced on each run (the demo never overwrites a folder itself).
DEMO_OUT ?= demo_out
demo: install
	rm -rf $(DEMO_OUT)
	$(BIN)/egomocap demo --out $(DEMO_OUT)

test: install
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# The inner loop: no test that starts ROS processes over DDS (`ros`) or takes over ~10 s (`slow`).
test-fast: install
	$(BIN)/python -m pytest -q -m "not ros and not slow" $(PYTEST_ARGS)

# The suite twice in a row beside two busy loops (issue 18's check; about 35 min on 2 cores).
test-under-load: install
	$(BIN)/python tests/under_load.py --hogs 2 --runs 2

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log
