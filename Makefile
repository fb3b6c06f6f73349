# Two commands on a fresh machine: `make test` and `make demo`. Both bootstrap .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-dev

.PHONY: test test-fast demo demo-sitl demo-px4-sitl lint bench browser clean venv install

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP) browser
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# Chromium for the preview page's browser test: Debian's package where apt is there to
# use (as root); elsewhere nothing is installed and that test skips, saying why.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 || \
	  { DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null 2>&1 && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1; } || \
	  echo "make browser: chromium not installed; the browser test will skip"; } || true

# Pure functions and small integration: the tests to run while working (under a minute).
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow and not sitl"

demo: $(STAMP)
	$(BIN)/paddypilot demo

# The same scenario on the real ArduPilot Rover firmware (SITL in a private network
# namespace; ../shared/sitl or $$PADDYPILOT_SITL).
demo-sitl: $(STAMP)
	$(BIN)/paddypilot demo --mavlink sitl

# A 20 m lane on the real PX4 firmware (SITL's SIH rover; ../shared/px4-sitl or
# $$PADDYPILOT_PX4_SITL).
demo-px4-sitl: $(STAMP)
	$(BIN)/paddypilot demo --mavlink px4-sitl --distance 20

bench: $(STAMP)
	$(BIN)/paddypilot bench --suite $(if $(wildcard ../shared/datasets/crdld-train),--dataset ../shared/datasets/crdld-train)

lint: $(STAMP)
	$(BIN)/ruff check .

# On the boat's computer, as root: the companion in a venv of its own at $(PREFIX), a
# commented config at $(CONFIG) if there is none, and the systemd unit and udev rules
# (`paddypilot service`; SERVICE_ARGS e.g. "--camera-usb 046d:0825 --autopilot-usb 2dae:1016").
PREFIX ?= /opt/paddypilot
CONFIG ?= /etc/paddypilot/paddypilot.toml
SERVICE_ARGS ?=
install:
	$(PY) -m venv $(PREFIX)/.venv
	$(PREFIX)/.venv/bin/python -m pip install -q --upgrade pip
	$(PREFIX)/.venv/bin/python -m pip install -q .
	@test -f $(CONFIG) || { mkdir -p $(dir $(CONFIG)) && $(PREFIX)/.venv/bin/paddypilot config --init $(CONFIG); }
	$(PREFIX)/.venv/bin/paddypilot service --config $(CONFIG) $(SERVICE_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
