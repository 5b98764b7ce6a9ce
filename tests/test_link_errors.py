"""A link that cannot be opened is one line that names it once and says what to do
(issue 14, item 6): the real CLI, real python-can and pyserial, no rig."""

from __future__ import annotations

import subprocess
import sys

import serial

from maglev_hil import exitcodes
from maglev_hil.link.opening import open_failure


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *args, "--no-rt"],
                          capture_output=True, text=True, timeout=120)


def only_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr and r.stdout == "", r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_a_socketcan_bus_that_cannot_open_says_what_to_do():
    # here socketcan fails for want of the CAN address family (no vcan module); on a
    # machine with it, for want of the device: the same line either way
    r = cli("--transport", "can", "--interface", "socketcan", "--channel", "nosuchcan0")
    assert r.returncode == exitcodes.TRANSPORT_ERROR
    line = only_line(r)
    assert line.startswith("maglev-hil: error: can socketcan:nosuchcan0 node 1: cannot open")
    for needle in ("can0 or vcan0", "`ip link`", "--interface slcan", "virtual"):
        assert needle in line, needle


def test_a_missing_serial_port_is_one_line_naming_the_port_once():
    r = cli("--transport", "serial", "--port", "/dev/nonexistent")
    assert r.returncode == exitcodes.TRANSPORT_ERROR
    line = only_line(r)
    assert line == ("maglev-hil: error: serial /dev/nonexistent: cannot open: No such file or "
                    "directory")


def test_the_rig_side_names_its_port_once_too():
    r = subprocess.run([sys.executable, "-m", "maglev_hil", "rig", "--port", "/dev/nonexistent"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == exitcodes.TRANSPORT_ERROR
    assert only_line(r).count("/dev/nonexistent") == 1


def test_open_failure_keeps_the_reason_and_drops_pyserials_repetitions():
    p = "/dev/ttyX"
    exc = serial.SerialException(2, f"could not open port {p}: [Errno 2] No such file or "
                                    f"directory: '{p}'")
    assert open_failure(exc, p) == "No such file or directory"
    exc = serial.SerialException(11, f"Could not exclusively lock port {p}: [Errno 11] "
                                     "Resource temporarily unavailable")
    assert open_failure(exc, p) == ("another process holds its exclusive lock (Resource "
                                    "temporarily unavailable)")
    url = "socket://127.0.0.1:1"
    exc = serial.SerialException(f"Could not open port {url}: [Errno 111] Connection refused")
    assert open_failure(exc, url) == "Connection refused"
    assert open_failure(ValueError("bad baud"), p) == "bad baud"
