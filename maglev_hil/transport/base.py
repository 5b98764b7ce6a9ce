"""The transport interface: what the loop needs from a rig link, and nothing more.

Modelled on python-can's ``BusABC``: the public methods own the state checks, the idempotent
``close()``, the context manager and the link statistics; a backend overrides only the
underscored hooks (``_open``, ``_arm``, ``_disarm``, ``_read_internal``, ``_write``,
``_close``). The loop sees typed messages (`SensorSample`, `DriveCommand`), never bytes, so a
serial or CAN backend only has to decode into the same types.

Lifecycle (ros2_control's INACTIVE/ACTIVE split): ``open()`` connects and returns the rig's
`RigInfo` (protocol version, status); sensor frames can be read from then on. ``arm()`` lets
the rig drive the coils; a command with ``enable=False`` never does. ``close()`` is safe to
repeat and is also called by ``__exit__``.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, NamedTuple

from firmware_protocol import PROTOCOL_VERSION_MAJOR, WATCHDOG_DEFAULT_MS, RigState
from maglev_hil.link.stats import LinkStats
from maglev_hil.link.status import STATUS_ARMED, STATUS_FAULTED, STATUS_UPPER_VALID
from maglev_hil.rig_faults import fault_names

#: The protocol version this host speaks; ``open()`` refuses a rig reporting another major.
PROTOCOL_VERSION = PROTOCOL_VERSION_MAJOR


class TransportError(RuntimeError):
    """The link failed (port missing, rig silent, wrong protocol version): exit status 4."""


class TransportOpenError(TransportError):
    """The link could not be opened: no such port or bus, refused, wrong protocol version."""


class LinkLostError(TransportError):
    """The link failed mid-run (a device unplugged, the rig gone silent for good)."""


class TransportClosedError(TransportError):
    """A read or write on a transport that is not open."""


@dataclass(slots=True)
class SensorSample:
    """One sensor sample from the rig, already decoded.

    seq: the rig's sequence counter, unwrapped by the backend (the wire carries 8 bits, see
    firmware_protocol/SPEC.md; the link statistics use it modulo 2**16);
    rig_time_us: the rig's timestamp of the sample;
    x1_m / x1b_m: the two sensor positions (the paper's controllers use x1_m only);
    status: STATUS_* bits (`link.status`); fault_code: the rig's fault code when
    STATUS_FAULTED is set; rx_ns: host monotonic time the frame was received (for the
    frame-age check).
    """

    seq: int
    rig_time_us: int
    x1_m: float
    x1b_m: float
    status: int
    fault_code: int = 0
    rx_ns: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.status & STATUS_ARMED)

    @property
    def faulted(self) -> bool:
        return bool(self.status & STATUS_FAULTED)

    @property
    def sensor_valid(self) -> bool:
        """The upper sensor (x1_m, the one the controllers use) is valid."""
        return bool(self.status & STATUS_UPPER_VALID)


class DriveCommand(NamedTuple):
    """One command to the rig: answers the sensor frame `seq`; volts on both coils.

    The paper's controllers drive the upper coil only (lower_v = 0). enable=False makes the
    rig drive 0 V whatever the voltages say. Immutable, and cheap to build: one is made every
    cycle.
    """

    seq: int
    upper_v: float
    lower_v: float = 0.0
    enable: bool = True


def make_drive(seq: int, upper_v: float, enable: bool = True) -> DriveCommand:
    """The command of one cycle (lower coil unused: 0 V); 0 V on both coils if not enabled."""
    if not enable:
        return DriveCommand(seq, 0.0, 0.0, False)
    return DriveCommand(seq, upper_v, 0.0, True)


@dataclass(frozen=True)
class RigInfo:
    """What the rig reports at connect: the version/status check before arming."""

    protocol_version: int
    firmware: str
    status: int
    fault_code: int = 0


#: The keys of the summary's `rig` object, the same on every transport (docs/json-summary.md):
#: what a backend does not know is None.
RIG_SUMMARY_KEYS = ("protocol", "state", "faults", "fault_names", "watchdog_ms", "watchdog",
                    "watchdog_trips", "watchdog_trip_s", "host_stalls", "missed_commands",
                    "frames", "cycles", "status")


def rig_summary(**fields: Any) -> dict[str, Any]:
    """The `rig` object of a run's summary: RIG_SUMMARY_KEYS in order, None where not given;
    `state` as its name in lower case and `fault_names` from `faults` (firmware_protocol's
    RigState and Fault)."""
    unknown = set(fields) - set(RIG_SUMMARY_KEYS)
    if unknown:
        raise ValueError(f"not rig summary keys: {sorted(unknown)}")
    out = dict.fromkeys(RIG_SUMMARY_KEYS)
    out.update(fields)
    state = out["state"]
    if state is not None and not isinstance(state, str):
        out["state"] = (RigState(state).name.lower() if state in set(RigState)
                        else f"unknown ({state})")
    faults = out["faults"]
    if faults is not None:
        out["fault_names"] = fault_names(faults)
    return out


@dataclass(frozen=True)
class TransportOptions:
    """Everything a backend may be built from; each backend uses what applies to it and
    rejects (TransportError or ValueError) what it cannot honour, e.g. free_run on a real link.
    """

    period_s: float = 1e-3
    plant: Any = None  # config.PlantConfig, for the virtual rig
    seed: int = 0
    noise_std_m: float | None = None
    free_run: bool = False
    model_latency: bool = False  # virtual: a command acts when written, not at its sample
    inject: tuple[str, ...] = ()  # fault injections "kind@frame" (virtual transport)
    url: str | None = None  # port / channel of a real link


class Transport(ABC):
    """A link to one rig. Subclasses override the underscored hooks only."""

    name = "abstract"
    _is_open = False  # class attribute: a half-built transport needs no cleanup

    def __init__(self) -> None:
        self.stats = LinkStats()
        self._last_seq = -1
        self._last_rx_ns = 0
        self.info: RigInfo | None = None
        #: What the host should hear about the rig before the run (one line each, printed
        #: by the main job after arming): e.g. a rig with no overvoltage limit
        self.warnings: list[str] = []

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> RigInfo:
        """Connect and read the rig's version and status; refuses an incompatible rig."""
        if self._is_open:
            assert self.info is not None
            return self.info
        info = self._open()
        self._is_open = True
        self.info = info
        if info.protocol_version != PROTOCOL_VERSION:
            self.close()
            raise TransportError(f"{self.name}: rig speaks protocol version "
                                 f"{info.protocol_version}, this host {PROTOCOL_VERSION}")
        return info

    def arm(self, timeout_s: float = 1.0) -> None:
        """Let the rig drive the coils (it still obeys each command's enable bit)."""
        self._check_open()
        self._arm(timeout_s)

    def clear_fault(self) -> None:
        """Clear the rig's latched fault (ClearFault): the rig returns to IDLE and may be
        armed again; TransportError if it stays faulted."""
        self._check_open()
        self._clear_fault()

    def disarm(self) -> None:
        """Stop driving the coils; safe to call in any state."""
        if self._is_open:
            self._disarm()

    def close(self) -> None:
        """Disarm and release the link; idempotent."""
        if not self._is_open:
            return
        try:
            self._disarm()
        finally:
            self._is_open = False
            self._close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    def __enter__(self) -> Transport:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the cycle ---------------------------------------------------------------------------
    def read(self, deadline_ns: int, now_ns: int = 0) -> SensorSample | None:
        """The newest sensor frame received by `deadline_ns` (time.monotonic_ns), or None.

        `now_ns`: the caller's own clock reading taken right before the call (the loop's wake
        time), so a backend that needs "now" (the virtual rig) need not read the clock again;
        0: the backend reads it. A frame the loop has already seen (same seq) counts as
        missing, so a backend that re-delivers its last frame cannot hide a silent rig.
        """
        if not self._is_open:
            raise TransportClosedError(f"{self.name}: read on a closed transport")
        frame = self._read_internal(deadline_ns, now_ns)
        st = self.stats
        if frame is None or frame.seq == self._last_seq:
            st.missing_frames += 1
            return None
        st.frames_in += 1
        if self._last_seq >= 0:
            gap = (frame.seq - self._last_seq) & 0xFFFF
            if gap > 1:
                st.lost_frames += gap - 1
        self._last_seq = frame.seq
        self._last_rx_ns = frame.rx_ns
        return frame

    def write(self, cmd: DriveCommand) -> None:
        """Send one command; a command answering the newest frame closes a round trip."""
        if not self._is_open:
            raise TransportClosedError(f"{self.name}: write on a closed transport")
        self._write(cmd)
        st = self.stats
        st.frames_out += 1
        if cmd.seq == self._last_seq and self._last_rx_ns:
            st.add_rtt(time.monotonic_ns() - self._last_rx_ns)

    def truth(self) -> tuple[float, float] | None:
        """The true state (x1, x2) at the newest frame, where the backend knows it (virtual)."""
        return None

    # -- what the link and the rig do to a command -------------------------------------------
    #: The step in which the link carries a coil voltage [V] (0.0: exactly, as a float)
    command_resolution_v = 0.0
    #: The rig driver's known voltage bounds [V]: it clamps an enabled command to them
    command_limits_v: tuple[float, float] = (-math.inf, math.inf)

    def applied_voltage(self, upper_v: float) -> float:
        """The voltage the rig's upper coil gets for an enabled command of `upper_v`: as the
        link carries it (`_carried`: its resolution) clamped to `command_limits_v`; a NaN
        drives 0 V. What the loop tells the estimator, so that the rounding is not an
        unexplained acceleration to it."""
        v = self._carried(upper_v)
        if v != v:
            return 0.0
        lo, hi = self.command_limits_v
        return hi if v > hi else (lo if v < lo else v)

    def _carried(self, upper_v: float) -> float:
        """`upper_v` as the link delivers it to the rig (here: exactly)."""
        return upper_v

    def _check_open(self) -> None:
        if not self._is_open:
            raise TransportClosedError(f"{self.name}: transport is not open")

    # -- backend hooks -----------------------------------------------------------------------
    #: True for a backend that steps its plant one period per read, as fast as it goes
    free_run = False
    #: The largest |coil voltage| the host may command (the safety limits), set by the main
    #: job: a wire transport refuses to arm a rig whose overvoltage limit is below it
    max_command_v: float | None = None
    #: The rig's command watchdog as the host knows it (SPEC.md §5: 5 ms unless set)
    watchdog_s = WATCHDOG_DEFAULT_MS * 1e-3

    @classmethod
    def add_arguments(cls, group: Any) -> None:
        """Add this backend's own command-line options to an argparse group (none here).

        The main job adds every backend's group; an option of a backend other than the one
        chosen is refused if the user set it."""
        return None

    @classmethod
    def from_args(cls, args: Any, period_s: float, plant: Any,
                  inject: tuple[str, ...] = ()) -> Transport:
        """Build the backend from the parsed command line (its own options on `args`), the
        loop's period, the plant config and the rig-side injections."""
        return cls.from_options(TransportOptions(period_s=period_s, plant=plant, inject=inject))

    @classmethod
    @abstractmethod
    def from_options(cls, opts: TransportOptions) -> Transport:
        """Build the backend from options given in code (tests, tools)."""

    @abstractmethod
    def _open(self) -> RigInfo:
        """Connect; return the rig's version and status. Raise TransportError on failure."""

    @abstractmethod
    def _arm(self, timeout_s: float) -> None:
        """Arm the rig and wait (up to timeout_s) until it reports armed."""

    def _clear_fault(self) -> None:
        """Send ClearFault and check that the rig is IDLE (a backend that cannot: an error)."""
        raise TransportError(f"{self.name}: this transport cannot clear a rig fault")

    @abstractmethod
    def _disarm(self) -> None:
        """Disarm the rig (best effort; must not raise on a dead link)."""

    @abstractmethod
    def _read_internal(self, deadline_ns: int, now_ns: int) -> SensorSample | None:
        """The newest frame by the deadline (drop older ones, counting them), or None;
        `now_ns` is the caller's current monotonic time, or 0 when it has none."""

    @abstractmethod
    def _write(self, cmd: DriveCommand) -> None:
        """Encode and send one command."""

    @abstractmethod
    def _close(self) -> None:
        """Release the link."""
