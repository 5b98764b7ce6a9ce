"""The rig's latched fault bits (firmware_protocol.Fault) in words: what tripped and what to do.

One sentence per bit, so every line that reports a rig fault (a faulted frame mid-run, a rig
faulted at connect, a fault right after Arm) says the same thing; the code stays at the end
of the line for whoever searches the protocol's tables for it.
"""

from __future__ import annotations

from firmware_protocol import Fault

#: What each bit means and what to do about it.
_WHAT: dict[Fault, str] = {
    Fault.WATCHDOG: "rig watchdog tripped: no command reached the rig within its watchdog",
    Fault.ESTOP: "rig emergency stop latched (an Estop request reached the rig)",
    Fault.SENSOR_INVALID: "rig latched an invalid sensor: its position sensor reported "
                          "invalid while armed (check the sensor, its target and its cable)",
    Fault.OVERVOLTAGE: "rig latched overvoltage: an enabled command exceeded the rig's own "
                       "voltage limit (the safety config's voltage bounds must lie inside it)",
    Fault.BAD_STREAM: "rig latched a bad stream: it refused frames many times in a row while "
                      "armed (noise on the cable, a wrong baud rate or bitrate, another "
                      "host on the link)",
    Fault.INTERNAL: "rig internal fault: the firmware detected an error of its own (see "
                    "the rig's own log)",
}


def fault_names(bits: int) -> list[str]:
    """The names of latched fault bits, lower case (`watchdog`, `bad_stream`, ...)."""
    return [n.lower() for f in Fault if bits & f and (n := f.name)]


def describe(bits: int, *, silence_s: float | None = None,
             watchdog_s: float | None = None) -> str:
    """One line for latched fault bits; for the watchdog, the host's silence when known
    (`silence_s`: since its last command) against the rig's `watchdog_s`."""
    parts = []
    for bit, what in _WHAT.items():
        if not bits & bit:
            continue
        if bit is Fault.WATCHDOG and silence_s is not None and watchdog_s is not None:
            if silence_s > watchdog_s:
                what = (f"rig watchdog tripped: the host was silent for "
                        f"{silence_s * 1e3:.1f} ms (> {watchdog_s * 1e3:g} ms)")
            else:  # the host kept writing: what it wrote did not reach the rig in time
                what = (f"rig watchdog tripped although the host was silent for no more than "
                        f"{silence_s * 1e3:.1f} ms of its {watchdog_s * 1e3:g} ms: its "
                        f"commands did not reach the rig in time (the link delayed or lost "
                        f"them)")
        if bit is Fault.WATCHDOG:
            what += "; see docs/realtime.md"
        parts.append(what)
    unknown = bits & ~sum(_WHAT)
    if unknown:
        parts.append(f"unknown fault bits 0x{unknown:02x}")
    if not parts:
        parts.append("rig reports FAULTED with no fault bit set")
    return f"{'; '.join(parts)} (fault code 0x{bits:02x})"
