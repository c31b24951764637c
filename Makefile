# handctl: all set-up lives here, so a fresh clone needs only `make demo` or `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# First-party plugins are separate distributions (plugins/*/pyproject.toml), installed the way
# a user installs a third-party one.
PLUGINS := $(dir $(wildcard plugins/*/pyproject.toml))
# Debian packages: speech synthesis and audio mixing for the voice corpus, the AVR toolchain
# and Arduino core for the firmware, simavr to run it (libsimavr-dev: the test harness that
# feeds the simulated UART is built against libsimavr); CMU's sphinxtrain, sphinxbase-utils and
# pocketsphinx (its tools only) for `handctl voice adapt` (speaker adaptation).
DEB_PACKAGES := espeak-ng sox gcc-avr avr-libc binutils-avr arduino-mk arduino-core-avr simavr \
	libsimavr-dev sphinxtrain sphinxbase-utils pocketsphinx
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test bench lint clean venv sysdeps

venv: $(STAMP)

$(STAMP): pyproject.toml $(wildcard plugins/*/pyproject.toml)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]' $(foreach p,$(PLUGINS),-e $(p))
	touch $(STAMP)

# Installs the Debian packages only when one is missing (apt-get needs root or sudo).
sysdeps:
	@ok=1; for b in espeak-ng sox avr-gcc simavr sphinx_fe pocketsphinx_mdef_convert; do \
	  command -v $$b >/dev/null || ok=0; done; \
	test -x /usr/lib/sphinxtrain/bw || ok=0; \
	test -f /usr/share/arduino/Arduino.mk || ok=0; \
	test -f /usr/include/simavr/sim_avr.h || ok=0; \
	if [ $$ok = 0 ]; then \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
	  $(SUDO) apt-get install -y -qq --no-install-recommends $(DEB_PACKAGES); fi

demo: $(STAMP)
	$(BIN)/handctl grasp --hand H2 --object C22 --height 2.5 --controller event

test: sysdeps $(STAMP)
	$(BIN)/ruff check handctl tests benchmarks plugins
	$(BIN)/mypy
	$(MAKE) -C firmware firmware host simavr
	# One test file per worker (--dist loadfile): a file's module fixtures are built once.
	$(BIN)/python -m pytest -n auto --dist loadfile

bench: sysdeps $(STAMP)
	$(BIN)/python benchmarks/run.py

lint: $(STAMP)
	$(BIN)/ruff check handctl tests benchmarks plugins
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build *.egg-info firmware/build
