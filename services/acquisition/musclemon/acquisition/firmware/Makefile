# The bedside firmware for an Arduino Uno and its emulator (README.md). Nothing is downloaded: the
# toolchain is Debian's (gcc-avr avr-libc arduino-core-avr arduino-mk; simavr libsimavr-dev
# libelf-dev for the emulator). Everything goes to $(BUILD), outside git.
#
#   make -C services/acquisition/musclemon/acquisition/firmware            firmware (ELF, HEX) + emulator + size report
#   make -C services/acquisition/musclemon/acquisition/firmware firmware   the sketch only
#   make -C services/acquisition/musclemon/acquisition/firmware emulator   the emulated Uno only
#   make -C services/acquisition/musclemon/acquisition/firmware clean
FW_DIR := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
BUILD ?= $(abspath $(FW_DIR)/../../../build/firmware)
UNO_DIR := $(BUILD)/uno
ARDUINO_CORE := /usr/share/arduino/hardware/arduino/avr/cores/arduino
ARDUINO_VARIANT := /usr/share/arduino/hardware/arduino/avr/variants/standard
ELF := $(UNO_DIR)/musclemon_hx711.elf
EMU := $(BUILD)/uno_hx711_emu
FLASH_BYTES := 32256  # 32 KiB less the 512-byte optiboot bootloader
RAM_BYTES := 2048

.PHONY: all firmware emulator size clean
all: firmware emulator size

firmware: $(ELF)

# arduino-mk tracks the sketch, the core and their dependencies itself: always ask it. First the
# sketch alone with every warning an error (the core's own warnings are not ours to fix).
$(ELF): FORCE
	avr-g++ -fsyntax-only -Os -x c++ -include Arduino.h -std=gnu++11 -mmcu=atmega328p -DF_CPU=16000000L \
	  -DARDUINO=1819 -DARDUINO_ARCH_AVR -DDECIMAL_DIG=17 -I$(ARDUINO_CORE) -I$(ARDUINO_VARIANT) \
	  -Wall -Wextra -Werror $(FW_DIR)/musclemon_hx711/musclemon_hx711.ino
	$(MAKE) --no-print-directory -C $(FW_DIR)/musclemon_hx711 -f $(FW_DIR)/uno.mk OBJDIR=$(UNO_DIR) \
	  $(UNO_DIR)/musclemon_hx711.hex
FORCE:

emulator: $(EMU)

$(EMU): $(FW_DIR)/emulator/uno_hx711_emu.c | $(BUILD)
	$(CC) -std=gnu11 -O2 -Wall -Wextra -Werror $$(pkg-config --cflags simavr simavrparts) $< -o $@ \
	  $$(pkg-config --libs --static simavr) -lm

$(BUILD):
	mkdir -p $@

# "text+data" is what goes to flash, "data+bss" what is in RAM before the stack.
size: firmware
	@avr-size -A $(ELF) | awk -v F=$(FLASH_BYTES) -v R=$(RAM_BYTES) \
	  '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} END{ \
	   printf "flash %d of %d bytes (%.1f %%), RAM %d of %d bytes (%.1f %%) before the stack\n", \
	   t+d, F, 100*(t+d)/F, d+b, R, 100*(d+b)/R }'

clean:
	rm -rf $(BUILD)
