#!/bin/sh
# The firmware's build and emulation tools (docs/firmware.md), from Debian's archive:
# gcc-arm-none-eabi, libnewlib-arm-none-eabi (newlib-nano's memset/memcpy for the image,
# its semihosting stdio for the test harness), qemu-system-arm (the mps2-an386 board) and
# make. Installs only what is missing; nothing at all when everything is there. Part of
# the README's test command (tests/test_firmware.py needs them).
set -eu
need=""
command -v arm-none-eabi-gcc >/dev/null 2>&1 || need="$need gcc-arm-none-eabi"
[ -f /usr/lib/arm-none-eabi/lib/thumb/v7e-m+fp/hard/libc_nano.a ] ||
    need="$need libnewlib-arm-none-eabi"
command -v qemu-system-arm >/dev/null 2>&1 || need="$need qemu-system-arm"
command -v make >/dev/null 2>&1 || need="$need make"
[ -z "$need" ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup_firmware_toolchain: no apt-get here; install the equivalents of:$need" >&2
    exit 1
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "setup_firmware_toolchain: installing$need" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends $need >/dev/null
