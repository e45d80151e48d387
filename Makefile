# The two commands: `make sim` (full simulation session, default paper scenario)
# and `make test`. Both create .venv (Python 3.11) on first use.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# ament_index (MCAP schema lookup) needs the venv on AMENT_PREFIX_PATH; the
# PyPI ROS wheels do not set it.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: sim test test-fast bench venv clean

venv: $(STAMP)

$(STAMP): setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[ros,test]'
	touch $(STAMP)

sim: $(STAMP)
	$(BIN)/dar-sim $(SIM_ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -q test $(TEST_ARGS)

# The unit tests only: no rclpy, no host-timed verdict, nothing over ~3 s.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q test -m "not ros and not realtime and not slow" $(TEST_ARGS)

bench: $(STAMP)
	$(BIN)/dar-bench $(BENCH_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
