"""The rig's command watchdog for a frame period: the host asks for it and the rig process
defaults to it, so both ends take it from here."""

from __future__ import annotations

import math

from firmware_protocol import WATCHDOG_DEFAULT_MS, WATCHDOG_MAX_MS


def watchdog_ms_for(period_s: float) -> int:
    """The rig's watchdog for a frame period: the default 5 ms, or two periods if longer."""
    return min(WATCHDOG_MAX_MS, max(WATCHDOG_DEFAULT_MS, math.ceil(2e3 * period_s - 1e-9)))
