"""The transport interface: what the loop needs from a rig link, and nothing more.

Modelled on python-can's ``BusABC``: the public methods own the state checks, the idempotent
``close()``, the context manager and the link statistics; a backend overrides only the
underscored hooks (``_open``, ``_arm``, ``_disarm``, ``_read_internal``, ``_write``,
``_close``, ``_traits`` and the report's). What the main job needs to know of a backend goes
through two frozen objects, `LinkTraits` (before the run) and `TransportReport` (after it),
so nothing outside a backend reads its options or branches on its type. The loop sees typed
messages (`SensorSample`, `DriveCommand`), never bytes, so a serial or CAN backend only has to
decode into the same types.

Lifecycle (ros2_control's INACTIVE/ACTIVE split): ``open()`` connects and returns the rig's
`RigInfo` (protocol version, status; ``clear_fault`` clears a latched fault); sensor frames
can be read from then on. ``arm()`` lets the rig drive the coils; a command with
``enable=False`` never does. ``close()`` disarms and releases; it is safe to repeat and is
also called by ``__exit__``.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

from firmware_protocol import PROTOCOL_VERSION_MAJOR
from maglev_hil.link.stats import LinkStats
from maglev_hil.link.status import STATUS_ARMED, STATUS_FAULTED, STATUS_UPPER_VALID

# re-exported: the backends and tests import them from here
from maglev_hil.transport.report import RIG_SUMMARY_KEYS as RIG_SUMMARY_KEYS
from maglev_hil.transport.report import SETTING_KEYS as SETTING_KEYS
from maglev_hil.transport.report import LinkTraits as LinkTraits
from maglev_hil.transport.report import TransportReport as TransportReport
from maglev_hil.transport.report import rig_summary as rig_summary
from maglev_hil.transport.report import settings as settings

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


@contextmanager
def error_check(exception_type: type[TransportError], where: str) -> Iterator[None]:
    """Any other exception raised inside becomes one `exception_type` line naming `where`
    (python-can's `error_check`): a driver's error is wrapped once, here at the transport's
    boundary, and a TransportError (already one line) passes unchanged."""
    try:
        yield
    except TransportError:
        raise
    except Exception as exc:  # noqa: BLE001 - drivers raise anything; wrapped once
        raise exception_type(f"{where}: {one_line(exc)}") from exc


def one_line(exc: BaseException) -> str:
    """One line of an exception (a driver's message may span lines), at most 200 chars."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:200] + "..."


class Transport(ABC):
    """A link to one rig, built by its backend's factory (`transport.factory`) or its typed
    constructor. The public surface is what the main job and the loop use: `open`, `arm`,
    `read`, `write`, `close`, `truth`, `stats`, `traits` and `report()`; subclasses override
    the underscored hooks only (tests/test_transport_api.py holds the set)."""

    name: ClassVar[str] = "abstract"
    _is_open = False  # class attribute: a half-built transport needs no cleanup

    def __init__(self) -> None:
        self.stats = LinkStats()
        self._last_seq = -1
        self._last_rx_ns = 0
        self._info: RigInfo | None = None
        #: the largest |coil voltage| the host may command (`arm`'s max_command_v): a wire
        #: transport refuses to arm a rig whose overvoltage limit is below it
        self._max_command_v: float | None = None
        #: what the host should hear about the rig before the run (one line each, returned
        #: by `arm`): e.g. a rig with no overvoltage limit
        self._warnings: list[str] = []

    @property
    def traits(self) -> LinkTraits:
        """What this link does to a run (`LinkTraits`), from the backend's `_traits`."""
        return self._traits()

    # -- lifecycle -------------------------------------------------------------------------
    def open(self, clear_fault: bool = False) -> RigInfo:
        """Connect and read the rig's version and status; refuses an incompatible rig.

        clear_fault: a rig latched faulted at connect is sent ClearFault (it returns to IDLE
        and may be armed; a TransportError if it stays faulted); the RigInfo returned is
        still the status at connect, so the caller can say what was cleared."""
        if self._is_open:
            assert self._info is not None
            return self._info
        with error_check(TransportOpenError, self.name):
            info = self._open()
        self._is_open = True
        self._info = info
        if info.protocol_version != PROTOCOL_VERSION:
            self.close()
            raise TransportOpenError(f"{self.name}: rig speaks protocol version "
                                     f"{info.protocol_version}, this host {PROTOCOL_VERSION}")
        if clear_fault and info.status & STATUS_FAULTED:
            self._clear_fault()
        return info

    def arm(self, timeout_s: float = 1.0,
            max_command_v: float | None = None) -> tuple[str, ...]:
        """Let the rig drive the coils (it still obeys each command's enable bit); returns the
        warnings the host should print (one line each).

        max_command_v: the largest |coil voltage| the host may command (the safety limits):
        a wire transport refuses to arm a rig whose overvoltage limit is below it."""
        self._check_open()
        self._max_command_v = max_command_v
        with error_check(TransportError, self.name):  # the caller's close() then disarms
            self._arm(timeout_s)
        return tuple(self._warnings)

    def close(self) -> None:
        """Disarm and release the link; idempotent."""
        if not self._is_open:
            return
        try:
            self._disarm()
        finally:
            self._is_open = False
            self._close()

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
        """The true state (x1, x2) at the newest frame, where the backend models the plant
        (virtual): the loop logs it each cycle beside the measurement; None on a wire."""
        return None

    def report(self, with_arrays: bool = False) -> TransportReport:
        """The backend's side of the run (`TransportReport`): the summary's `rig` and run
        settings, the final truth and, `with_arrays`, the log's arrays (a copy of a whole
        run's record: asked for once); valid after `close`."""
        return TransportReport(rig=self._rig_report(), settings=self._settings(),
                               arrays=self._arrays() if with_arrays else {},
                               truth=self.truth(), warnings=tuple(self._warnings))

    def _check_open(self) -> None:
        if not self._is_open:
            raise TransportClosedError(f"{self.name}: transport is not open")

    # -- backend hooks -----------------------------------------------------------------------
    @abstractmethod
    def _traits(self) -> LinkTraits:
        """This backend's `LinkTraits`."""

    def _rig_report(self) -> dict[str, Any] | None:
        """The summary's `rig` object (`rig_summary`), None if the backend knows no rig."""
        return None

    def _settings(self) -> dict[str, Any]:
        """The run settings this backend decided (`settings`)."""
        return settings(free_run=self._traits().free_run)

    def _arrays(self) -> dict[str, Any]:
        """Whole-run arrays for the log (none here)."""
        return {}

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
