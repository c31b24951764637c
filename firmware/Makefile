# handctl firmware: `make` builds the sketch with Debian's arduino-mk (packages arduino-mk,
# arduino-core-avr, gcc-avr, avr-libc; `make sysdeps` at the top level installs them) and
# checks its flash and RAM against the board. No user configuration is read: everything
# arduino-mk needs is set here.
#
#   make                      Uno (ATmega328P, 16 MHz): build/uno/firmware.hex
#   make BOARD=nano           Nano (ATmega328P, A6/A7 for sensors 7 and 8)
#   make BOARD=nano-old       Nano with the old bootloader (uploads at 57600 baud)
#   make BOARD=mega           Mega 2560
#   make upload PORT=/dev/ttyACM0        flash it (avrdude through arduino-mk)
#   make host                 the protocol core as a host shared library (for the tests)
#   make simavr               a libsimavr harness that runs firmware.elf (for the tests)
#   make FW_BAUD=57600        another line rate (the host must use the same)
#   make FW_DEFINES=-DPAD_ACTIVE_LOW=0   pads that drive their pin high

BOARD ?= uno
FW_BAUD ?= 115200

ifeq ($(BOARD),uno)
  BOARD_TAG := uno
else ifeq ($(BOARD),nano)
  BOARD_TAG := nano
  BOARD_SUB := atmega328
else ifeq ($(BOARD),nano-old)
  BOARD_TAG := nano
  BOARD_SUB := atmega328old
else ifeq ($(BOARD),mega)
  BOARD_TAG := mega
  BOARD_SUB := atmega2560
else
  $(error BOARD=$(BOARD) is not supported; use uno, nano, nano-old or mega)
endif

# Debian's layout; nothing from ~/.arduino15 or a sketchbook.
ARDUINO_DIR   := /usr/share/arduino
ARDMK_DIR     := /usr/share/arduino
AVR_TOOLS_DIR := /usr
AVRDUDE_CONF  := /etc/avrdude.conf
ARDUINO_SKETCHBOOK := $(CURDIR)/build/sketchbook
ARDUINO_PREFERENCES_PATH := /dev/null
USER_LIB_PATH := $(CURDIR)/build/sketchbook/libraries
ARDUINO_QUIET := 1
TARGET        := firmware
OBJDIR        := $(CURDIR)/build/$(BOARD)
MONITOR_PORT  ?= $(PORT)
# Build options for the sketch (e.g. FW_DEFINES=-DPAD_ACTIVE_LOW=0); CPPFLAGS itself must not
# be set on the command line, which would replace arduino-mk's own flags.
FW_DEFINES    ?=
CPPFLAGS      += -DFW_BAUD=$(FW_BAUD)UL $(FW_DEFINES)
# Debian's avr-gcc 5.4 defines DECIMAL_DIG for C99 only, while the core's WString.cpp
# (arduino-core-avr 1.8.7) needs it in C++ too: give it the compiler's own value.
CXXFLAGS      += -DDECIMAL_DIG=__DECIMAL_DIG__

# Objects depend on a stamp of the build options, rewritten only when they change, so a
# build with other FW_BAUD or FW_DEFINES never leaves objects of the previous one behind.
FLAGS_STAMP := $(OBJDIR)/build-options
COMMON_DEPS := $(FLAGS_STAMP)
$(shell mkdir -p $(OBJDIR) && echo '$(FW_BAUD) $(FW_DEFINES)' | cmp -s - $(FLAGS_STAMP) || \
  echo '$(FW_BAUD) $(FW_DEFINES)' > $(FLAGS_STAMP))

FW_ELF := $(OBJDIR)/$(TARGET).elf
HOST_DIR := $(CURDIR)/build/host

.DEFAULT_GOAL := firmware

include $(ARDMK_DIR)/Arduino.mk

.PHONY: firmware size-check host simavr

# The board's limits come from the Arduino core's boards.txt, as the IDE reads them.
MAX_FLASH := $(HEX_MAXIMUM_SIZE)
MAX_RAM := $(call PARSE_BOARD,$(BOARD_TAG),upload.maximum_data_size)
ifeq ($(MAX_RAM),)
  MAX_RAM := $(call PARSE_BOARD,$(BOARD_TAG),menu.cpu.$(BOARD_SUB).upload.maximum_data_size)
endif

firmware: all size-check

# Flash = .text + .data (the initial values are stored in flash); RAM = .data + .bss, before
# the stack, which needs a few hundred bytes more at run time.
size-check: $(TARGET_HEX)
	@set -- $$($(AVR_TOOLS_DIR)/bin/avr-size -A $(FW_ELF) | \
	  awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} END{print t+d, d+b}'); \
	flash=$$1; ram=$$2; \
	echo "firmware $(BOARD): flash $$flash of $(MAX_FLASH) bytes ($$((100*flash/$(MAX_FLASH)))%)," \
	     "RAM $$ram of $(MAX_RAM) bytes ($$((100*ram/$(MAX_RAM)))%) before the stack"; \
	test $$flash -le $(MAX_FLASH) || { echo "firmware: too big for the $(BOARD)'s flash" >&2; exit 1; }; \
	test $$((ram + 256)) -le $(MAX_RAM) || { echo "firmware: leaves under 256 bytes of RAM for the stack" >&2; exit 1; }

HOST_CFLAGS := -std=c99 -O2 -Wall -Wextra -Werror -pedantic

host: $(HOST_DIR)/libfwcore.so

$(HOST_DIR)/libfwcore.so: fw_core.c fw_core.h
	@mkdir -p $(HOST_DIR)
	gcc $(HOST_CFLAGS) -fPIC -shared -o $@ fw_core.c

simavr: $(HOST_DIR)/fw_simavr

$(HOST_DIR)/fw_simavr: host/fw_simavr.c
	@mkdir -p $(HOST_DIR)
	gcc -std=gnu99 -O2 -Wall -Wextra -I/usr/include/simavr -o $@ host/fw_simavr.c \
	  $$(pkg-config --libs simavr 2>/dev/null || echo -lsimavr -lelf)
