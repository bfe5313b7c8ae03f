#!/bin/sh
# magfit C core CI: configure, build (-Werror) and run CTest in float (firmware
# configuration, -O2) and double, each with the tests built with -ffast-math; then, when
# arm-none-eabi-gcc is installed, cross-compile the library for Cortex-M4F (-Os) and print
# its code size. Usage: c/ci.sh [build-root]
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
if [ $# -ge 1 ]; then
    ROOT=$1
else
    ROOT=$(mktemp -d "${TMPDIR:-/tmp}/magfit-c-ci.XXXXXX")
    trap 'rm -rf "$ROOT"' EXIT
fi
JOBS=$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 2)

for cfg in float double; do
    if [ "$cfg" = double ]; then dbl=ON; else dbl=OFF; fi
    echo "== magfit C core: $cfg"
    cmake -S "$HERE" -B "$ROOT/$cfg" -DCMAKE_BUILD_TYPE=Release -DMAGFIT_USE_DOUBLE=$dbl >/dev/null
    cmake --build "$ROOT/$cfg" -j "$JOBS" >/dev/null
    (cd "$ROOT/$cfg" && ctest --output-on-failure)
done

if command -v arm-none-eabi-gcc >/dev/null 2>&1; then
    echo "== Cortex-M4F cross-compile (float, -Os)"
    mkdir -p "$ROOT/arm"
    for src in "$HERE"/magfit/*.c; do
        arm-none-eabi-gcc -std=c99 -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os \
            -ffunction-sections -fdata-sections \
            -Wall -Wextra -Werror -Wconversion -Wdouble-promotion -Wshadow -pedantic \
            -I"$HERE/magfit" -c "$src" -o "$ROOT/arm/$(basename "$src" .c).o"
    done
    arm-none-eabi-size -t "$ROOT"/arm/*.o
else
    echo "== arm-none-eabi-gcc not installed: cross-compile skipped"
fi
