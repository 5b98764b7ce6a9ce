# The rig firmware for the mps2-an386 (Cortex-M4F, QEMU) with Debian's arm-none-eabi
# toolchain (gcc-arm-none-eabi, libnewlib-arm-none-eabi): docs/firmware.md.
#
#   make [PERIOD_US=1000] [WATCHDOG_MS=5] [SEED=1] [BUILD=build]
#     $(B)/fw.elf       the firmware: core + codec + state machine + simulated rig + board
#     $(B)/fw.map       its link map; $(B)/*.su, *.ci: stack usage and call graph
#     $(B)/harness.elf  firmware_protocol/c/mp_harness.c on the M4 (semihosting: stdio,
#                       files), for the scenario replay
#     $(B)/bench.elf    the tick counted on the M4 (QEMU -icount, semihosting output)
#   make posix          $(B)/fw_posix: the same firmware with the POSIX HAL, for the host
#   make size         arm-none-eabi-size of fw.elf

CROSS ?= arm-none-eabi-
CC := $(CROSS)gcc
SIZE := $(CROSS)size
PERIOD_US ?= 1000
WATCHDOG_MS ?= 5
SEED ?= 1
BUILD ?= build
B := $(BUILD)/p$(PERIOD_US)-w$(WATCHDOG_MS)-s$(SEED)
PROTO := ../firmware_protocol/c

ARCH := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
WARN := -std=c99 -Wall -Wextra -Werror -Wdouble-promotion -Wfloat-conversion -Wshadow
CFLAGS := $(ARCH) $(WARN) -O2 -g -ffunction-sections -fdata-sections -fno-common \
          -I core -I sim -I board/mps2_an386 -I $(PROTO) \
          -DFW_PERIOD_US=$(PERIOD_US)u -DFW_WATCHDOG_MS=$(WATCHDOG_MS)u -DSIM_SEED=$(SEED)u
FW_FLAGS := -fstack-usage -fcallgraph-info=su
LDFLAGS := $(ARCH) -nostartfiles -Wl,--gc-sections -T board/mps2_an386/link.ld

CORE := core/fw_rig.c $(PROTO)/maglev_protocol.c $(PROTO)/mp_rig.c
SIM := sim/sim_plant.c sim/sim_rig.c
BOARD := board/mps2_an386/startup.c board/mps2_an386/board.c

FW_OBJ := $(addprefix $(B)/fw/,$(notdir $(CORE:.c=.o) $(SIM:.c=.o) $(BOARD:.c=.o)))
BENCH_OBJ := $(addprefix $(B)/bench/,$(notdir $(CORE:.c=.o) $(SIM:.c=.o))) \
             $(B)/bench/bench.o $(B)/bench/startup.o
HARNESS_OBJ := $(addprefix $(B)/harness/,maglev_protocol.o mp_rig.o mp_harness.o \
               harness_start.o)
vpath %.c core sim board/mps2_an386 test $(PROTO)
DEPS := $(wildcard core/*.h sim/*.h board/mps2_an386/*.h $(PROTO)/*.h) Makefile

HOST_CC ?= cc
POSIX_SRC := $(CORE) $(SIM) posix/posix_hal.c

.PHONY: all size clean posix
all: $(B)/fw.elf $(B)/harness.elf $(B)/bench.elf

$(B)/fw/%.o: %.c $(DEPS)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) $(FW_FLAGS) -c $< -o $@

$(B)/bench/%.o: %.c $(DEPS)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) -c $< -o $@

# the host harness as it is (stdio, the heap of newlib's semihosting library); gcc 12's
# format-overflow analysis misreads its bounded sprintf calls
$(B)/harness/%.o: %.c $(DEPS)
	@mkdir -p $(@D)
	$(CC) $(ARCH) -std=c99 -Wall -Wextra -Werror -Wno-format-overflow -O2 -g -I $(PROTO) -c $< -o $@

$(B)/fw.elf: $(FW_OBJ) board/mps2_an386/link.ld
	$(CC) $(LDFLAGS) --specs=nano.specs -Wl,-Map=$(B)/fw.map $(FW_OBJ) -o $@

$(B)/bench.elf: $(BENCH_OBJ) board/mps2_an386/link.ld
	$(CC) $(LDFLAGS) --specs=nano.specs $(BENCH_OBJ) -o $@

$(B)/harness.elf: $(HARNESS_OBJ) test/harness.ld
	$(CC) $(ARCH) -nostartfiles -T test/harness.ld --specs=rdimon.specs $(HARNESS_OBJ) -o $@

posix: $(B)/fw_posix

$(B)/fw_posix: $(POSIX_SRC) $(DEPS)
	@mkdir -p $(@D)
	$(HOST_CC) -std=c99 -Wall -Wextra -Werror -Wdouble-promotion -O2 -I core -I sim \
	    -I $(PROTO) $(POSIX_SRC) -o $@

size: $(B)/fw.elf
	$(SIZE) $<

clean:
	rm -rf $(BUILD)
