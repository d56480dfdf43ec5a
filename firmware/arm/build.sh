#!/bin/sh
# Cross-compile the firmware core for the nRF52's Cortex-M4F and print its size.
#   firmware/arm/build.sh OUT_DIR [CONTROLLER_HEADER]
# Needs arm-none-eabi-gcc (Debian: gcc-arm-none-eabi, libnewlib-arm-none-eabi).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
firmware=$(dirname "$here")
out=${1:?usage: build.sh OUT_DIR [CONTROLLER_HEADER]}
header=${2:-$firmware/controller/default.h}
mkdir -p "$out/generated"
cp "$header" "$out/generated/daq_controller.h"
cpu="-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard"
cflags="$cpu -std=c11 -Os -ffunction-sections -fdata-sections -ffp-contract=off -fstack-usage
  -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wsign-conversion -Wdouble-promotion -Werror
  -I$firmware/include -I$out/generated"
for precision in double float; do
  defines=""
  [ "$precision" = float ] && defines="-DFW_SINGLE_PRECISION"
  objects=""
  for source in link control core; do
    # shellcheck disable=SC2086
    arm-none-eabi-gcc $cflags $defines -c "$firmware/src/$source.c" -o "$out/$source-$precision.o"
    objects="$objects $out/$source-$precision.o"
  done
  # shellcheck disable=SC2086
  arm-none-eabi-gcc $cflags $defines $objects "$here/size_probe.c" -o "$out/size-probe-$precision.elf" \
    --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections
  echo "== Cortex-M4F, controller in $precision: the core's objects, then a whole linked image"
  # shellcheck disable=SC2086
  arm-none-eabi-size $objects
  arm-none-eabi-size "$out/size-probe-$precision.elf"
  state=$(arm-none-eabi-nm -S "$out/size-probe-$precision.elf" | awk '$4 == "core" {print $2}')
  echo "fw_core (all of the core's state, statically allocated): $((0x$state)) bytes"
  deepest=$(cat "$out"/*-"$precision".su | sort -t"$(printf '\t')" -k2 -n | tail -1)
  echo "largest stack frame of a core function: $deepest"
done
