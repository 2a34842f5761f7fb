# The C firmware: the policy emitted as C by dsp-codegen, compiled for a Cortex-M4F with the
# strict warning set, linked with dsp-math (the runtime's own sin, exp, ...) and newlib
# (semihosting, and the plant's sinf/cosf), run on QEMU mps2-an386.
#
#   make            # build/firmware.elf (generates build/policy.c first)
#   make run        # run it under qemu-system-arm
#   make size       # flash and RAM of the image and of the policy alone
#   make POLICY=../policies/LunarLanderContinuous-v2.json MATH=platform size
#
# MATH=exact (the default) calls dsp_sinf, ... from libdsp_math.a, built here by cargo for the
# target; MATH=platform calls newlib's sinf, ... instead (not the runtime's results).

POLICY   ?= ../policies/CartPoleContinuous-v0.json
MATH     ?= exact
CODEGEN  ?= cargo run --quiet --release --manifest-path ../../Cargo.toml -p dsp-codegen --
DSP_MATH ?= ../../target/thumbv7em-none-eabihf/release/libdsp_math.a
CC       := arm-none-eabi-gcc
ARCH     := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
WARNINGS := -std=c99 -Wall -Wextra -pedantic -Werror -Wdouble-promotion -Wfloat-conversion -Wconversion \
            -Wstrict-prototypes -Wmissing-prototypes
CFLAGS   := $(ARCH) $(WARNINGS) -ffp-contract=off -Os -ffunction-sections -fdata-sections -Ibuild
LDFLAGS  := $(ARCH) --specs=rdimon.specs -T link.ld -Wl,--gc-sections -nostartfiles -lm

# The archive goes after -lm -lc -lgcc: it also carries the Rust runtime's copies of sinf, memcpy, ...
# (compiler_builtins), which must not take the place of the C library's for the rest of the
# firmware (the plant calls newlib's sinf and cosf).
MATH_LIB := $(if $(filter exact,$(MATH)),$(DSP_MATH))

build/firmware.elf: build/policy.o build/main.o build/startup.o link.ld $(MATH_LIB)
	$(CC) $(filter %.o,$^) $(LDFLAGS) -lc -lgcc $(MATH_LIB) -o $@

# The static library with the runtime's math, for this target (an archive: only the functions
# the policy calls are linked).
$(DSP_MATH):
	cargo build --release --manifest-path ../../Cargo.toml -p dsp-math --target thumbv7em-none-eabihf

build/policy.c build/policy.h: $(POLICY) | build
	$(CODEGEN) --emit c --math $(MATH) -o build/policy $(POLICY)

build/%.o: build/%.c build/policy.h
	$(CC) $(CFLAGS) -c $< -o $@

build/%.o: %.c build/policy.h
	$(CC) $(CFLAGS) -c $< -o $@

build:
	mkdir -p build

run: build/firmware.elf
	qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -semihosting-config enable=on,target=native -kernel $<

size: build/firmware.elf
	arm-none-eabi-size build/policy.o build/firmware.elf

clean:
	rm -rf build

.PHONY: run size clean
