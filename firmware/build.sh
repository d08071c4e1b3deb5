#!/bin/bash
# Build the firmware for the Arduino Micro (ATmega32U4) with Debian's packages only
# (gcc-avr, avr-libc, arduino-core-avr), print flash and RAM use, and fail if they do not
# fit the Micro: 28,672 B of flash (the bootloader takes the rest) and 2,560 B of RAM, of
# which STACK_RESERVE is kept free for the stack.
#
#   firmware/build.sh            -> firmware/build/avr/bikelab.hex (and .elf): the Micro's
#   firmware/build.sh --pil      -> firmware/build/pil/bikelab.elf: the same sources with one
#                                   flag, BIKELAB_PIL, that moves the protocol from the native
#                                   USB Serial to USART1 (the sketch's own driver), for the
#                                   AVR emulator (docs/firmware.md)
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
AVR=${ARDUINO_AVR:-/usr/share/arduino/hardware/arduino/avr}
FLAG=""
case "${1:-}" in
  "") ;;
  --pil) FLAG="-DBIKELAB_PIL" ;;
  *) echo "build.sh: unknown option ${1} (expected nothing or --pil)" >&2; exit 2 ;;
esac
if [ -n "$FLAG" ]; then
  # The emulator loads no bootloader: the whole 32 KB is the limit. The USART driver and its
  # buffers come on top of the Micro's build; the stack's high-water mark is measured in the
  # emulator instead (tests/firmware/test_pil.py).
  OUT=${OUT:-$HERE/build/pil}; FLASH_MAX=32768; STACK_RESERVE=${STACK_RESERVE:-384}
  LIMIT="the ATmega32U4's"
else
  OUT=${OUT:-$HERE/build/avr}; FLASH_MAX=28672; STACK_RESERVE=${STACK_RESERVE:-512}
  LIMIT="the Micro's"
fi
RAM_MAX=2560

for tool in avr-gcc avr-g++ avr-size avr-objcopy; do
  command -v $tool >/dev/null || { echo "build.sh: $tool not found (apt-get install gcc-avr avr-libc)" >&2; exit 2; }
done
[ -d "$AVR/cores/arduino" ] || { echo "build.sh: no Arduino core at $AVR (apt-get install arduino-core-avr)" >&2; exit 2; }

mkdir -p "$OUT"
MCU="-mmcu=atmega32u4 -DF_CPU=16000000L -DARDUINO=10807 -DARDUINO_AVR_MICRO -DARDUINO_ARCH_AVR -DUSB_VID=0x2341 -DUSB_PID=0x8037 $FLAG"
USB=('-DUSB_MANUFACTURER="Unknown"' '-DUSB_PRODUCT="Arduino Micro"')
INC="-I$AVR/cores/arduino -I$AVR/variants/micro -I$AVR/libraries/Wire/src -I$AVR/libraries/Wire/src/utility -I$HERE/core"
# -mstrict-X (the X register for indirect access only): ~60 B less flash.
COMMON="-Os -mstrict-X -g -mcall-prologues -mrelax -flto -ffunction-sections -fdata-sections -MMD -DDECIMAL_DIG=17"
CFLAGS="$COMMON -std=gnu11"
CXXFLAGS="$COMMON -std=gnu++11 -fpermissive -fno-exceptions -fno-threadsafe-statics -Wno-error=narrowing"

objs=""
compile() {  # source, object
  case "$1" in
    *.c) avr-gcc -c $CFLAGS $MCU "${USB[@]}" $INC "$1" -o "$2" ;;
    *.S) avr-gcc -c -x assembler-with-cpp $COMMON $MCU "${USB[@]}" $INC "$1" -o "$2" ;;
    *) avr-g++ -c $CXXFLAGS $MCU "${USB[@]}" $INC "$@" ;;
  esac
}

for src in "$AVR"/cores/arduino/*.c "$AVR"/cores/arduino/*.cpp "$AVR"/cores/arduino/*.S \
           "$AVR"/libraries/Wire/src/Wire.cpp "$AVR"/libraries/Wire/src/utility/twi.c; do
  obj="$OUT/core_$(basename "$src").o"
  case "$src" in
    *.cpp) avr-g++ -c $CXXFLAGS $MCU "${USB[@]}" $INC "$src" -o "$obj" ;;
    *) compile "$src" "$obj" ;;
  esac
  objs="$objs $obj"
done
avr-gcc-ar rcs "$OUT/arduino_core.a" $objs 2>/dev/null || avr-ar rcs "$OUT/arduino_core.a" $objs

mine=""
for src in "$HERE"/core/wire.cpp "$HERE"/core/brain.cpp "$HERE"/core/robot.cpp; do
  obj="$OUT/$(basename "$src").o"
  avr-g++ -c $CXXFLAGS -Wall -Wextra $MCU "${USB[@]}" $INC "$src" -o "$obj"
  mine="$mine $obj"
done
avr-g++ -c $CXXFLAGS -Wall -Wextra $MCU "${USB[@]}" $INC -x c++ "$HERE/bikelab/bikelab.ino" -o "$OUT/bikelab.ino.o"
mine="$mine $OUT/bikelab.ino.o"

avr-gcc -Os -g -flto -fuse-linker-plugin -mcall-prologues -mrelax -Wl,--gc-sections -mmcu=atmega32u4 -o "$OUT/bikelab.elf" $mine "$OUT/arduino_core.a" -lm
avr-objcopy -O ihex -R .eeprom "$OUT/bikelab.elf" "$OUT/bikelab.hex"

# Flash = .text + .data (initialised data is copied from flash); RAM = .data + .bss.
set -- $(avr-size -A "$OUT/bikelab.elf" | awk '$1==".text"{t=$2} $1==".data"{d=$2} $1==".bss"{b=$2} END{print t+0, d+0, b+0}')
text=$1; data=$2; bss=$3
flash=$((text + data)); ram=$((data + bss))
echo "flash: $flash of $FLASH_MAX bytes ($((100 * flash / FLASH_MAX))%)"
echo "ram:   $ram of $RAM_MAX bytes ($((100 * ram / RAM_MAX))%), $((RAM_MAX - ram)) left for the stack (need $STACK_RESERVE)"
echo "hex:   $OUT/bikelab.hex"
echo "elf:   $OUT/bikelab.elf"
status=0
[ "$flash" -le "$FLASH_MAX" ] || { echo "build.sh: flash over $LIMIT limit" >&2; status=1; }
[ $((ram + STACK_RESERVE)) -le "$RAM_MAX" ] || { echo "build.sh: RAM leaves less than $STACK_RESERVE B for the stack" >&2; status=1; }
exit $status
