"""The rig's end of a wire link: what its firmware does with messages, around the rig model.

`RigEndpoint` turns the host's messages into `Rig` calls and the rig's cycles into messages,
through `link.codec.RigCodec` (never the codec directly), with no I/O and no clock: the
caller passes the rig time (int ns) and the monotonic time of each event, and sends what
comes back.

  * `tick(t_ns)`: one rig cycle: the SensorFrame of a sample at t_ns (none when an
    injection silences the sensor), the Status pages every 100 ms, and Status page 0 at once
    whenever the state or the latched faults changed (so a host knows the fault code of a
    FAULTED frame before the frame itself). `sent(seq, now_ns)` when the frame went out.
  * `on_message(msg, t_ns, now_ns)`: a Control is executed and answered (GetVersion from a
    host of another major is refused with VERSION_MISMATCH and one line on `log`); a
    CoilCommand goes to the state machine (armed, fresh, within the limit: obeyed) and its
    round trip is timed, from the send of the SensorFrame it answers to its arrival, for
    the first command answering each frame. A command the rig ignores because it is not
    armed (a host between runs, a host still sending after a fault) is counted
    (`commands_ignored`), not recorded: the rig may sit idle for as long as a user leaves it.
  * `arm_frame`: the index, counted from the first accepted Arm, of the frame the next
    `tick` makes (-1 before it): the rig process's fault drills count from it, so that
    "frame 3500" is 3.5 s into the armed run however long the host took to start and arm.
  * `out_of_range_at`: from that frame after the Arm on, the sensor reads beyond its range
    (a drill: the frame goes out saturated with its valid bit clear, as SPEC §1 says).
  * `refused(n, t_ns)`: n frames the port's decoder refused (BAD_STREAM counts them).
  * the session: whenever the state machine's session changes (Arm opens one; Disarm,
    Estop, a fault or the watchdog ends it), `set_session` tells the port's decoder, so only
    that session's CoilCommands pass its CRC.
  * `record`: what was sent (per frame: seq, rig time, wire position, status) and what came
    in (per command the rig did not ignore: arrival, answers_seq, voltages, enable, obeyed,
    round trip), for the rig's `--log`: two fixed-size rings (`rowring.RowRing`, the newest
    rows; a `--log` writer takes every row out as it comes); `summary()` for its `--json`.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_protocol import STATUS_PERIOD_MS
from maglev_hil.link.codec import (
    CoilCommand,
    Control,
    Message,
    Opcode,
    Reason,
    Result,
    RigCodec,
    version_line,
)
from maglev_hil.link.stats import LinkStats
from maglev_hil.rig.model import Rig
from maglev_hil.rig.record import DEFAULT_CAPACITY
from maglev_hil.rig.rowring import RowRing

STATUS_PERIOD_NS = STATUS_PERIOD_MS * 1_000_000
_OPCODES = frozenset(int(o) for o in Opcode)
_NO_SEND = -1


#: Per frame: seq, rig time [ns], the wire's position code, status bits (-1: not sent).
TX_DTYPE = np.dtype([("seq", "<i8"), ("t_ns", "<i8"), ("pos", "<i8"), ("status", "<i8")])
#: Per command: arrival [rig ns], answers_seq, upper/lower [mV], enable, obeyed, round trip
#: [ns] (-1: not the first command answering its frame).
RX_DTYPE = np.dtype([("t_ns", "<i8"), ("answers", "<i8"), ("upper_mv", "<i8"),
                     ("lower_mv", "<i8"), ("enable", "<i8"), ("obeyed", "<i8"),
                     ("rtt_ns", "<i8")])


class EndpointRecord:
    """What went out (`tx`, a row per frame) and came in (`rx`, a row per command not
    ignored), each a fixed-size ring of the newest `capacity` rows."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        self.tx = RowRing(struct.Struct("<4q"), TX_DTYPE, capacity)
        self.rx = RowRing(struct.Struct("<7q"), RX_DTYPE, capacity)

    def rings(self) -> dict[str, RowRing]:
        """The rings by their columns' prefix in the rig's --log (tx_seq, rx_t_ns, ...)."""
        return {"tx": self.tx, "rx": self.rx}

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows held, a column each (tx_seq, ..., rx_rtt_ns)."""
        out = {}
        for prefix, ring in self.rings().items():
            rows = ring.window()
            out.update({f"{prefix}_{name}": rows[name].copy() for name in ring.dtype.names or ()})
        return out


class RigEndpoint:
    """The firmware's link logic for one `Rig` (see the module docstring).

    log: where one-line notices go (a refused handshake), default: nowhere.
    errors: the refusal counts of the rig's decoders (reported in Status pages 1 and 2).
    capacity: rows each of the record's rings holds.
    """

    def __init__(self, rig: Rig, codec: RigCodec | None = None,
                 log: Callable[[str], None] | None = None,
                 errors: Counter[Reason] | None = None,
                 set_session: Callable[[int], None] | None = None,
                 out_of_range_at: int = -1, capacity: int = DEFAULT_CAPACITY) -> None:
        self.rig = rig
        self.out_of_range_at = out_of_range_at if out_of_range_at >= 0 else 1 << 62
        self.codec = codec if codec is not None else RigCodec()
        self.log = log or (lambda line: None)
        self.errors: Counter[Reason] = errors if errors is not None else Counter()
        self.set_session = set_session or (lambda session: None)
        self._session = 0
        self.record = EndpointRecord(capacity)
        self.sent_ns = [0] * 256  # monotonic send time of the frame of each seq mod 256
        self.answered = bytearray(256)  # a command answering that frame has come
        self._last_state = (int(rig.sm.state), rig.sm.faults)
        self._next_status_ns = 0
        self.frames_sent = 0
        self.commands = 0
        self.commands_obeyed = 0
        self.commands_ignored = 0  # not armed: counted, not recorded
        self.controls: Counter[str] = Counter()
        self.refused_versions = 0
        self.rtt = LinkStats()  # for its preallocated round-trip histogram only
        self.arm_frame = -1  # see the module docstring

    # -- cycles ---------------------------------------------------------------------------
    def tick(self, t_ns: int) -> list[Message]:
        """One cycle at rig time t_ns: the messages to send (SensorFrame, Status pages)."""
        rig, codec = self.rig, self.codec
        since_arm = self.arm_frame
        if since_arm >= 0:
            self.arm_frame = since_arm + 1
        f = rig.sample(t_ns)
        out: list[Message] = []
        self._state_changed(out)
        if t_ns >= self._next_status_ns:
            out.extend(codec.status_pages(rig.sm, self.errors))
            self._next_status_ns = t_ns + STATUS_PERIOD_NS
        tx = self.record.tx
        if f is None:
            tx.append(rig.frames - 1, t_ns, 0, _NO_SEND)
            return out
        x1 = f.x1_m if since_arm < self.out_of_range_at else math.inf  # the sensor's range ends
        frame = codec.sensor_frame(f.seq, f.t_us, x1, f.status)
        tx.append(f.seq, t_ns, codec.position_code(frame), frame.status)
        self.answered[f.seq & 0xFF] = 0
        self.sent_ns[f.seq & 0xFF] = 0  # until `sent` says it left
        out.append(frame)
        return out

    def sent(self, seq: int, now_ns: int) -> None:
        """The frame of `seq` left at monotonic now_ns (round trips count from here)."""
        self.sent_ns[seq & 0xFF] = now_ns
        self.frames_sent += 1

    def _state_changed(self, out: list[Message]) -> None:
        sm = self.rig.sm
        if sm.session != self._session:
            self._session = sm.session
            self.set_session(sm.session)
        state = (int(sm.state), sm.faults)
        if state != self._last_state:
            self._last_state = state
            out.append(self.codec.summary_page(sm))

    def refused(self, n: int, t_ns: int) -> list[Message]:
        """n frames refused by the port's decoder at t_ns; what to send (a state change)."""
        refused = self.rig.sm.refused
        for _ in range(n):
            refused(t_ns)
        out: list[Message] = []
        self._state_changed(out)
        return out

    # -- the host's messages ----------------------------------------------------------------
    def on_message(self, msg: Message, t_ns: int, now_ns: int) -> list[Message]:
        """Handle one decoded message that arrived at rig time t_ns (monotonic now_ns);
        the replies to send."""
        if isinstance(msg, CoilCommand):
            self._command(msg, t_ns, now_ns)
            out: list[Message] = []
            self._state_changed(out)
            return out
        if isinstance(msg, Control):
            return self._control(msg, t_ns)
        return []  # another host's traffic, or a rig-to-host type: not for the rig

    def _command(self, cmd: CoilCommand, t_ns: int, now_ns: int) -> None:
        upper_v, lower_v, enable = self.codec.command_volts(cmd)
        obeyed = self.rig.command(upper_v, lower_v, enable, t_ns, answers_seq=cmd.answers_seq)
        self.commands += 1
        self.commands_obeyed += obeyed
        s = cmd.answers_seq
        rtt = -1
        if not self.answered[s] and self.sent_ns[s]:
            self.answered[s] = 1
            rtt = now_ns - self.sent_ns[s]
            self.rtt.add_rtt(rtt)
        if not obeyed and self.rig.sm.last_command == "ignored":
            self.commands_ignored += 1
            return
        self.record.rx.append(t_ns, s, cmd.upper_mv, cmd.lower_mv, int(cmd.enable),
                              int(obeyed), rtt)

    def _control(self, req: Control, t_ns: int) -> list[Message]:
        rig, codec = self.rig, self.codec
        self.controls[Opcode(req.opcode).name.lower() if req.opcode in _OPCODES
                      else f"opcode_{req.opcode}"] += 1
        if req.opcode == Opcode.GET_VERSION:
            host = codec.host_version(req)
            if host[0] != codec.major:
                self.refused_versions += 1
                self.log(f"refused a host speaking protocol {version_line(*host)} (this rig "
                         f"speaks {version_line(codec.major, codec.minor)})")
                if codec.major == codec.native_major:
                    rig.control(req.opcode, req.arg, t_ns)  # the firmware refuses it too
                result = Result.VERSION_MISMATCH
            elif codec.major == codec.native_major:
                result = rig.control(req.opcode, req.arg, t_ns)[0]
            else:
                result = Result.OK
            value = codec.version
        else:
            result, value = rig.control(req.opcode, req.arg, t_ns)
            if req.opcode == Opcode.ARM and result == Result.OK and self.arm_frame < 0:
                self.arm_frame = 0  # the drills' count starts at the next frame
        out: list[Message] = []
        self._state_changed(out)
        sm = rig.sm
        out.append(codec.reply(req, result, int(sm.state), sm.faults, value))
        return out

    # -- reporting -------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The link as the rig saw it."""
        rtt = self.rtt
        return {
            "protocol": version_line(self.codec.major, self.codec.minor),
            "frames_sent": self.frames_sent,
            "commands": self.commands,
            "commands_obeyed": self.commands_obeyed,
            "commands_ignored": self.commands_ignored,
            "controls": dict(self.controls),
            "refused_versions": self.refused_versions,
            "session": self.rig.sm.session,
            "stale_commands": self.rig.sm.stale_commands,
            "unsupported": self.rig.sm.unsupported,
            "bad_frames": {r.name.lower(): n for r, n in self.errors.items() if n},
            # to the microsecond (the histogram's upper bin edges), as the host's link stats
            "rtt_us": {"p50": rtt.rtt_percentile_us(0.5), "p99": rtt.rtt_percentile_us(0.99),
                       "max": rtt.rtt_max_ns / 1e3 if rtt.rtt_count else None,
                       "n": rtt.rtt_count},
        }
