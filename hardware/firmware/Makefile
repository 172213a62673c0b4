# Host unit tests of the portable protocol core, the cross-check tool, and the AVR build of the sketch.
#   make test               build and run the host unit tests (gcc)
#   make tools              build build/frame_tool (used by tests/test_rig_firmware.py)
#   make avr                build the Uno firmware (.hex) with arduino-mk + gcc-avr + avr-libc
#   make flash PORT=/dev/ttyACM0   upload it through the Uno's bootloader (avrdude)
#   make sim                the firmware plus build/rig_sim, which runs its .elf in simavr (libsimavr-dev), e.g.
#                           build/rig_sim --adc 1000,2000,2500,3000,4000 --linger 500 build/avr/rig_firmware.elf
#                           </dev/null >frames.bin (docs/rig.md, "The firmware in simavr")
# BUILD=DIR puts every output under DIR (default ./build).

BUILD ?= build
B := $(abspath $(BUILD))
HOSTCC ?= gcc
HOST_CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
CORE := rig_firmware/rig_protocol.c
HDR := rig_firmware/rig_protocol.h
# Debian's simavr.pc requires libelf.pc (libelf-dev) even for --cflags; the shared libsimavr links libelf
# itself, so without pkg-config's answer the plain include path and -lsimavr are enough.
SIMAVR_CFLAGS ?= $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS ?= $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

.PHONY: test tools avr sim flash clean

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

sim: avr $(B)/rig_sim

# gnu99, not -pedantic: sim_avr.h has a zero-length array, and the harness uses POSIX poll()/dup2().
$(B)/rig_sim: sim/rig_sim.c
	@mkdir -p $(B)
	$(HOSTCC) -std=gnu99 -O2 -Wall -Wextra -Werror $(SIMAVR_CFLAGS) -o $@ sim/rig_sim.c $(SIMAVR_LIBS)

flash:
	$(MAKE) -C rig_firmware -f ../arduino.mk OBJDIR=$(B)/avr MONITOR_PORT=$(or $(PORT),/dev/ttyACM0) upload

clean:
	rm -rf $(B)
