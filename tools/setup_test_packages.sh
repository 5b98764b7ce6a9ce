#!/bin/sh
# The Debian packages the test suite needs, from Debian's archive, in one apt transaction:
# - the firmware's build and emulation tools (docs/firmware.md): gcc-arm-none-eabi,
#   libnewlib-arm-none-eabi (newlib-nano's memset/memcpy for the image, its semihosting
#   stdio for the test harness), qemu-system-arm (the mps2-an386 board) and make
#   (tests/test_firmware.py);
# - the browser of the viewer's real-browser check: chromium and chromium-driver (selenium,
#   a test extra, drives it; tools/check_viewer.py, tests/test_webview.py).
# Installs only what is missing; nothing at all when everything is there. Part of the
# README's test command.
set -eu
need=""
command -v arm-none-eabi-gcc >/dev/null 2>&1 || need="$need gcc-arm-none-eabi"
[ -f /usr/lib/arm-none-eabi/lib/thumb/v7e-m+fp/hard/libc_nano.a ] ||
    need="$need libnewlib-arm-none-eabi"
command -v qemu-system-arm >/dev/null 2>&1 || need="$need qemu-system-arm"
command -v make >/dev/null 2>&1 || need="$need make"
command -v chromium >/dev/null 2>&1 || need="$need chromium"
command -v chromedriver >/dev/null 2>&1 || need="$need chromium-driver"
[ -z "$need" ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup_test_packages: no apt-get here; install the equivalents of:$need" >&2
    exit 1
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "setup_test_packages: installing$need" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends $need >/dev/null
