# The sketch for an Arduino Uno (ATmega328P, 16 MHz) with Debian's Arduino core and avr-gcc, through
# arduino-mk. Run from the sketch's folder by ./Makefile (`make -C services/acquisition/musclemon/acquisition/firmware`).
ARDUINO_DIR = /usr/share/arduino
BOARD_TAG = uno
ARDUINO_LIBS =
ARDUINO_QUIET = 1
TARGET = musclemon_hx711
# That core expects a newer libc than avr-gcc 5.4's, which lacks DECIMAL_DIG.
CPPFLAGS += -DDECIMAL_DIG=17
CXXFLAGS += -Wall -Wextra
include $(ARDUINO_DIR)/Arduino.mk
