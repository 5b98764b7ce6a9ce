"""The rig's end of a wire link: what its firmware does with messages, around the rig model.

`RigEndpoint` turns the host's messages into `Rig` calls and the rig's cycles into messages,
through `transport.codec.RigCodec` (never the codec directly), with no I/O and no clock: the
caller passes the rig time (int ns) and the monotonic time of each event, and sends what
comes back.

  * `tick(t_ns)`: one rig cycle: the SensorFrame of a sample at t_ns (none when an
    injection silences the sensor), the Status pages every 100 ms, and Status page 0 at once
    whenever the state or the latched faults changed (so a host knows the fault code of a
    FAULTED frame before the frame itself). `sent(seq, now_ns)` when the frame went out.
  * `on_message(msg, t_ns, now_ns)`: a Control is executed and answered (GetVersion from a
    host of another major is refused with VERSION_MISMATCH and one line on `log`); a
    CoilCommand goes to the state machine (armed, fresh, within the limit: obeyed) and its
    round trip is recorded, from the send of the SensorFrame it answers to its arrival, for
    the first command answering each frame.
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
    in (per command: arrival, answers_seq, voltages, enable, obeyed, round trip), for the
    rig's `--log`; `summary()` for its `--json`.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from maglev_hil.rig.model import Rig
from maglev_hil.transport.codec import (
    CoilCommand,
    Control,
    Message,
    Opcode,
    Reason,
    Result,
    RigCodec,
    version_line,
)

STATUS_PERIOD_NS = 100_000_000
_OPCODES = frozenset(int(o) for o in Opcode)
_NO_SEND = -1


def _q() -> array:
    return array("q")


class EndpointRecord:
    """Per-frame and per-command columns (growable arrays; the rig process is not the
    control process, and appends are amortised O(1))."""

    def __init__(self) -> None:
        self.tx_seq, self.tx_t_ns, self.tx_pos, self.tx_status = _q(), _q(), _q(), _q()
        self.rx_t_ns, self.rx_answers, self.rx_upper_mv, self.rx_lower_mv = _q(), _q(), _q(), _q()
        self.rx_enable, self.rx_obeyed, self.rx_rtt_ns = _q(), _q(), _q()

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.frombuffer(col, np.int64).copy() if len(col) else np.zeros(0, np.int64)
                for name, col in vars(self).items()}


class RigEndpoint:
    """The firmware's link logic for one `Rig` (see the module docstring).

    log: where one-line notices go (a refused handshake), default: nowhere.
    errors: the refusal counts of the rig's decoders (reported in Status pages 1 and 2).
    """

    def __init__(self, rig: Rig, codec: RigCodec | None = None,
                 log: Callable[[str], None] | None = None,
                 errors: Counter[Reason] | None = None,
                 set_session: Callable[[int], None] | None = None,
                 out_of_range_at: int = -1) -> None:
        self.rig = rig
        self.out_of_range_at = out_of_range_at if out_of_range_at >= 0 else 1 << 62
        self.codec = codec if codec is not None else RigCodec()
        self.log = log or (lambda line: None)
        self.errors: Counter[Reason] = errors if errors is not None else Counter()
        self.set_session = set_session or (lambda session: None)
        self._session = 0
        self.record = EndpointRecord()
        self.sent_ns = [0] * 256  # monotonic send time of the frame of each seq mod 256
        self.answered = bytearray(256)  # a command answering that frame has come
        self._last_state = (int(rig.sm.state), rig.sm.faults)
        self._next_status_ns = 0
        self.frames_sent = 0
        self.commands = 0
        self.commands_obeyed = 0
        self.controls: Counter[str] = Counter()
        self.refused_versions = 0
        self.rtt_ns: list[int] = []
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
        rec = self.record
        if f is None:
            rec.tx_seq.append(rig.frames - 1)
            rec.tx_t_ns.append(t_ns)
            rec.tx_pos.append(0)
            rec.tx_status.append(_NO_SEND)
            return out
        x1 = f.x1_m if since_arm < self.out_of_range_at else math.inf  # the sensor's range ends
        frame = codec.sensor_frame(f.seq, f.t_us, x1, f.status)
        rec.tx_seq.append(f.seq)
        rec.tx_t_ns.append(t_ns)
        rec.tx_pos.append(codec.position_code(frame))
        rec.tx_status.append(frame.status)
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
            self.rtt_ns.append(rtt)
        rec = self.record
        rec.rx_t_ns.append(t_ns)
        rec.rx_answers.append(s)
        rec.rx_upper_mv.append(cmd.upper_mv)
        rec.rx_lower_mv.append(cmd.lower_mv)
        rec.rx_enable.append(int(cmd.enable))
        rec.rx_obeyed.append(int(obeyed))
        rec.rx_rtt_ns.append(rtt)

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
        rtt = np.asarray(self.rtt_ns, np.float64) / 1e3
        return {
            "protocol": version_line(self.codec.major, self.codec.minor),
            "frames_sent": self.frames_sent,
            "commands": self.commands,
            "commands_obeyed": self.commands_obeyed,
            "controls": dict(self.controls),
            "refused_versions": self.refused_versions,
            "session": self.rig.sm.session,
            "stale_commands": self.rig.sm.stale_commands,
            "unsupported": self.rig.sm.unsupported,
            "bad_frames": {r.name.lower(): n for r, n in self.errors.items() if n},
            "rtt_us": {"p50": float(np.percentile(rtt, 50)) if rtt.size else None,
                       "p99": float(np.percentile(rtt, 99)) if rtt.size else None,
                       "max": float(rtt.max()) if rtt.size else None,
                       "n": int(rtt.size)},
        }
