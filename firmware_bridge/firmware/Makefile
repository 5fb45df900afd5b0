# vpigeon sync-device firmware (C99, no dynamic allocation).
#   make host     build/vpigeon-fw-host   the core as a virtual device on a pty
#   make test     build and run the C unit tests against ../vectors/vectors.txt
#   make avr      build/avr/vpigeon-fw.{elf,hex} for the ATmega328P + size report
#   make simavr   build/vpigeon-simavr    the AVR ELF in simavr, UART on a pty
#   make fuzz     build/fuzz_framer       libFuzzer harness of the receive path (clang)
#   make fuzz-smoke                       the same harness, random inputs, gcc + sanitizers
#   make flash PORT=/dev/ttyACM0          avrdude, Arduino bootloader
BUILD   := build
CC      ?= cc
CFLAGS  ?= -O2 -g
WARN    := -std=c99 -Wall -Wextra -Wshadow -Wconversion -Wno-sign-conversion -Werror
CORE    := src/core/crc16.c src/core/cobs.c src/core/proto.c src/core/framer.c \
           src/core/barcode.c src/core/fw.c src/core/fw_output.c
SIMHAL  := src/sim/hal_sim.c
HEADERS := $(wildcard src/*.h src/core/*.h src/sim/*.h src/avr/*.h tests/*.h)
TESTS   := tests/main.c tests/testdev.c tests/msgdesc.c tests/test_vectors.c \
           tests/test_codec.c tests/test_core.c tests/test_output.c \
           tests/test_ack_mask.c tests/test_ack_repeat.c
VECTORS ?= ../vectors/vectors.txt

AVR_CC   := avr-gcc
AVR_MCU  := atmega328p
AVR_FCPU := 16000000UL
AVR_CFLAGS := -mmcu=$(AVR_MCU) -DF_CPU=$(AVR_FCPU) -O2 -std=c99 -Wall -Wextra -Werror \
              -ffunction-sections -fdata-sections -Wl,--gc-sections
AVR_SRC  := $(CORE) src/avr/hal_avr.c src/avr/uart_avr.c src/avr/main.c
AVR_ELF  := $(BUILD)/avr/vpigeon-fw.elf

SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs --static simavr 2>/dev/null || echo -lsimavr -lelf) -lpthread -lutil

PORT ?= /dev/ttyACM0

.PHONY: all host test avr simavr fuzz fuzz-smoke flash clean
all: host test avr simavr

host: $(BUILD)/vpigeon-fw-host
$(BUILD)/vpigeon-fw-host: $(CORE) $(SIMHAL) src/posix/main_host.c $(HEADERS)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -o $@ $(CORE) $(SIMHAL) src/posix/main_host.c

$(BUILD)/test_core: $(CORE) $(SIMHAL) $(TESTS) $(HEADERS)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -fsanitize=address,undefined -fno-sanitize-recover=undefined \
	    -o $@ $(CORE) $(SIMHAL) $(TESTS)

test: $(BUILD)/test_core
	./$(BUILD)/test_core $(VECTORS)

avr: $(AVR_ELF)
	avr-size --format=avr --mcu=$(AVR_MCU) $(AVR_ELF)
$(AVR_ELF): $(AVR_SRC) $(HEADERS)
	@mkdir -p $(BUILD)/avr
	$(AVR_CC) $(AVR_CFLAGS) -o $@ $(AVR_SRC)
	avr-objcopy -O ihex -R .eeprom -R .mmcu $@ $(BUILD)/avr/vpigeon-fw.hex

simavr: $(BUILD)/vpigeon-simavr $(AVR_ELF)
$(BUILD)/vpigeon-simavr: src/simavr/vpigeon_simavr.c
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -std=gnu99 -Wall -Wextra -Werror $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS)

fuzz: $(BUILD)/fuzz_framer
$(BUILD)/fuzz_framer: tests/fuzz_framer.c $(CORE) $(SIMHAL) $(HEADERS)
	@mkdir -p $(BUILD)
	clang -g -O1 -fsanitize=fuzzer,address,undefined -o $@ tests/fuzz_framer.c $(CORE) $(SIMHAL)

# The same harness without clang: pseudo-random inputs under ASan/UBSan (a few seconds).
fuzz-smoke: $(BUILD)/fuzz_smoke
	./$(BUILD)/fuzz_smoke 20000
$(BUILD)/fuzz_smoke: tests/fuzz_framer.c $(CORE) $(SIMHAL) $(HEADERS)
	@mkdir -p $(BUILD)
	$(CC) -O1 -g -DFUZZ_SMOKE -fsanitize=address,undefined -fno-sanitize-recover=undefined \
	    -o $@ tests/fuzz_framer.c $(CORE) $(SIMHAL)

flash: $(AVR_ELF)
	avrdude -p m328p -c arduino -P $(PORT) -b 115200 -U flash:w:$(BUILD)/avr/vpigeon-fw.hex:i

clean:
	rm -rf $(BUILD)
