# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    := out
SHARED := ../shared/data

.PHONY: demo test lint bench train-enhancer sysdeps testdeps clean

# open3d loads libusb-1.0 at import time; install it from Debian when missing.
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "open3d needs the Debian package libusb-1.0-0; run:  sudo apt-get install -y libusb-1.0-0"; exit 1; \
	  fi; \
	fi

# The live view's browser test drives Debian's chromium (playwright uses it; it downloads no browser).
testdeps:
	@if [ ! -x /usr/bin/chromium ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing chromium (for the live view's browser test)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else \
	    echo "note: the browser test skips without the Debian package chromium:  sudo apt-get install -y chromium"; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory sysdeps
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $@

# The main job: `litmap demo --quick` simulates the paper's experiment (field profile): it calibrates the rig
# from the nominal one (boards, chart, a calib recording), then replays LIGHT and DARK evaluations and a walk
# with it into coloured maps and review .rrd files and prints the tables of figures against the truth; then
# the public VLP-16 capture is imported and mapped (LiDAR only).
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/litmap demo --out $(OUT)/demo --quick
	$(BIN)/litmap import $(SHARED)/velodyne/vlp-16-test-90deg-1-50-frames.pcap -o $(OUT)/vlp16.mcap --model VLP-16 --force
	$(BIN)/litmap replay $(OUT)/vlp16.mcap -o $(OUT)/vlp16.rrd --export $(OUT)/vlp16-map.ply --force
	@echo "demo done: open $(OUT)/demo/light.rrd, $(OUT)/demo/dark_on.rrd or $(OUT)/vlp16.rrd with '$(BIN)/litmap view FILE'"

test: $(STAMP)
	@$(MAKE) --no-print-directory testdeps
	$(BIN)/python -m pytest -q --durations=15

lint: $(STAMP)
	$(BIN)/ruff check recorder replay calib fusion mapping tools tests

bench: $(STAMP)
	$(BIN)/litmap bench

# Reproduces fusion/enhance/litnet.onnx: PyTorch CPU from the train extra, a fixed seed and step count.
train-enhancer: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[dev,train]'
	$(BIN)/python -m tools.enhancer.train

clean:
	rm -rf $(OUT) .pytest_cache
