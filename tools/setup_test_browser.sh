#!/bin/sh
# The browser of the viewer's real-browser check (tools/check_viewer.py, tests/test_webview.py),
# from Debian's archive: chromium and chromium-driver (selenium, a test extra, drives it).
# Installs only what is missing; nothing at all when both are there. Part of the README's
# test command. The package lists are fetched only if none is under an hour old (the
# firmware toolchain's set-up, just before it in that command, fetched them already).
set -eu
need=""
command -v chromium >/dev/null 2>&1 || need="$need chromium"
command -v chromedriver >/dev/null 2>&1 || need="$need chromium-driver"
[ -z "$need" ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup_test_browser: no apt-get here; install the equivalents of:$need" >&2
    exit 1
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "setup_test_browser: installing$need" >&2
if [ -z "$(find /var/lib/apt/lists -maxdepth 1 -name '*_Packages*' -mmin -60 2>/dev/null)" ]; then
    $sudo apt-get update -qq
fi
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends $need >/dev/null
