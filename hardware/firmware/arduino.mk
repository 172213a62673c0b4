# arduino-mk build of the Uno sketch; run from rig_firmware/ (the Makefile's `avr` and `flash` targets do).
ARDUINO_DIR ?= /usr/share/arduino
BOARD_TAG = uno
TARGET = rig_firmware
ARDUINO_LIBS =
OBJDIR ?= ../build/avr
MONITOR_PORT ?= /dev/ttyACM0
CFLAGS_STD = -std=gnu99
# Debian's Arduino core with avr-gcc 5.4: WString.cpp needs DECIMAL_DIG, which <float.h> hides in C++.
CXXFLAGS += -DDECIMAL_DIG=17

include $(ARDUINO_DIR)/Arduino.mk
