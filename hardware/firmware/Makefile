# Host unit tests of the portable protocol core, the cross-check tool, and the AVR build of the sketch.
#   make test               build and run the host unit tests (gcc)
#   make tools              build build/frame_tool (used by tests/test_rig_firmware.py)
#   make avr                build the Uno firmware (.hex) with arduino-mk + gcc-avr + avr-libc
#   make flash PORT=/dev/ttyACM0   upload it through the Uno's bootloader (avrdude)
# BUILD=DIR puts every output under DIR (default ./build).

BUILD ?= build
B := $(abspath $(BUILD))
HOSTCC ?= gcc
HOST_CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
CORE := rig_firmware/rig_protocol.c
HDR := rig_firmware/rig_protocol.h

.PHONY: test tools avr flash clean

test: $(B)/test_protocol
	$(B)/test_protocol

tools: $(B)/frame_tool

$(B)/test_protocol: test/test_protocol.c $(CORE) $(HDR)
	@mkdir -p $(B)
	$(HOSTCC) $(HOST_CFLAGS) -Irig_firmware -o $@ test/test_protocol.c $(CORE)

$(B)/frame_tool: test/frame_tool.c $(CORE) $(HDR)
	@mkdir -p $(B)
	$(HOSTCC) $(HOST_CFLAGS) -Irig_firmware -o $@ test/frame_tool.c $(CORE)

avr:
	$(MAKE) -C rig_firmware -f ../arduino.mk OBJDIR=$(B)/avr
	@echo "firmware: $(B)/avr/rig_firmware.hex"

flash:
	$(MAKE) -C rig_firmware -f ../arduino.mk OBJDIR=$(B)/avr MONITOR_PORT=$(or $(PORT),/dev/ttyACM0) upload

clean:
	rm -rf $(B)
