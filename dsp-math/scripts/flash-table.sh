#!/usr/bin/env bash
# Flash that dsp-math's functions take on thumbv7em-none-eabihf (Cortex-M4F), for every subset
# of them, in f32 and f64: prints the table that dsp-codegen/src/report.rs holds.
#
# Each subset is linked alone (a caller of just those functions, -nostdlib, --gc-sections)
# and its text+data measured with arm-none-eabi-size, minus the empty caller's. Functions
# share code (sin and cos their argument reduction; in f64 all of them the software
# double-precision routines, the M4F having only a single-precision FPU), hence a subset table
# rather than a sum. Needs arm-none-eabi-gcc; run from the repository root.
set -euo pipefail
cargo build --release --quiet -p dsp-math --target thumbv7em-none-eabihf
lib=$PWD/target/thumbv7em-none-eabihf/release/libdsp_math.a
arch=(-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
ops=(sin cos exp log abs sqrt tanh)
measure() { # type, functions...
    local ty=$1
    shift
    {
        echo "volatile $ty v;"
        for f in "$@"; do echo "$ty $f($ty);"; done
        echo "void entry(void);"
        echo "void entry(void) {"
        for f in "$@"; do echo "    v = $f(v);"; done
        echo "}"
    } >"$work/e.c"
    arm-none-eabi-gcc "${arch[@]}" -Os -c "$work/e.c" -o "$work/e.o"
    arm-none-eabi-gcc "${arch[@]}" -nostdlib -Wl,--gc-sections -Wl,-e,entry -Wl,--no-warn-execstack \
        "$work/e.o" "$lib" -o "$work/e.elf"
    arm-none-eabi-size "$work/e.elf" | awk 'NR == 2 { print $1 + $2 }'
}
for ty in float double; do
    base=$(measure $ty)
    row=()
    for mask in $(seq 0 127); do
        fs=()
        for i in "${!ops[@]}"; do
            if (((mask >> i) & 1)); then
                name=${ops[$i]}
                [ "$name" = abs ] && name=fabs
                if [ $ty = float ]; then fs+=("dsp_${name}f"); else fs+=("dsp_${name}"); fi
            fi
        done
        row+=($(($(measure $ty "${fs[@]}") - base)))
    done
    echo "$ty: [${row[*]}]" | sed 's/ /, /g; s/:,/:/'
done
