"""The Python runner of the rig scenarios (firmware_protocol/scenarios/): the twin of
``mp_harness scenario FILE``. Every step goes through the real codec -- a Control or
CoilCommand is encoded to a CAN frame and fed through a CanDecoder whose session follows
the state machine's, as a firmware's receive path does -- into ``RigStateMachine``, and
yields the same observation line as the C harness prints."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import firmware_protocol as fp
from maglev_hil.link.status import STATE_BITS, STATUS_LOWER_VALID, STATUS_UPPER_VALID
from maglev_hil.rig.state import RigStateMachine

_CONTROL_EVENTS = {"version": fp.Opcode.GET_VERSION, "arm": fp.Opcode.ARM,
                   "disarm": fp.Opcode.DISARM, "estop": fp.Opcode.ESTOP,
                   "clear": fp.Opcode.CLEAR_FAULT, "watchdog": fp.Opcode.SET_WATCHDOG}


@dataclass
class Step:
    number: int
    t_us: int
    event: str
    args: dict[str, str]
    expect: dict[str, str]
    line: int


@dataclass
class Result:
    observations: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)


def parse(path: Path) -> list[tuple[str, dict[str, str]] | Step]:
    """Config lines as ("config", args) and steps, in file order."""
    out: list[tuple[str, dict[str, str]] | Step] = []
    n = 0
    for lineno, raw in enumerate(path.read_text().splitlines(), 1):
        toks = raw.split("#", 1)[0].split()
        if not toks:
            continue
        if toks[0] == "config":
            out.append(("config", dict(t.split("=", 1) for t in toks[1:])))
            continue
        head, _, tail = " ".join(toks).partition(" -> ")
        words = head.split()
        args = dict(w.split("=", 1) for w in words[2:])
        expect = dict(w.split("=", 1) for w in tail.split())
        out.append(Step(n, int(words[0]), words[1], args, expect, lineno))
        n += 1
    return out


def _num(args: dict[str, str], key: str, default: int) -> int:
    return int(args[key], 0) if key in args else default


def can_feed(sm: RigStateMachine, rx: fp.CanDecoder, arb: int, payload: bytes,
             sensor_valid: bool, t_ns: int) -> tuple[str, fp.ControlReply | None]:
    """One CAN frame into the rig, as mp_rig_can_feed: (receiver verdict, reply or None)."""
    sm.poll(t_ns)  # a trip ends the session before the frame is checked
    rx.session = sm.session
    before = sum(rx.errors.values())
    msg = rx.feed(arb, payload, t_ns)
    if sum(rx.errors.values()) > before:
        sm.refused(t_ns)
        assert rx.last_error is not None
        return rx.last_error.reason.name.lower(), None
    if isinstance(msg, fp.CoilCommand):
        sm.command(t_ns, msg.answers_seq, msg.upper_mv, msg.lower_mv, msg.enable)
    elif isinstance(msg, fp.Control):
        result, value = sm.control(msg.opcode, msg.arg, t_ns, sensor_valid)
        return "ok", fp.ControlReply(msg.counter, msg.opcode, int(result), int(sm.state),
                                     sm.faults, value)
    return "ok", None


def run(path: Path) -> Result:
    res = Result()
    sm = RigStateMachine()
    rx = fp.CanDecoder(node_id=1)
    node = 1
    ctl_counter = prev_session = seen_session = 0
    for item in parse(path):
        if isinstance(item, tuple):
            a = item[1]
            node = _num(a, "node", 1)
            ov = _num(a, "overvoltage", fp.OVERVOLTAGE_NONE)
            sm = RigStateMachine(_num(a, "watchdog", fp.WATCHDOG_DEFAULT_MS), node_id=node,
                                 boot_epoch=_num(a, "epoch", 0),
                                 overvoltage_mv=None if ov == fp.OVERVOLTAGE_NONE else ov)
            rx = fp.CanDecoder(node_id=node)
            continue
        st, a, t = item, item.args, item.t_us * 1000
        extra = ""
        if st.event == "tick":
            sm.tick(t)
        elif st.event == "poll":
            sm.poll(t)
        elif st.event == "fault":
            sm.fault(_num(a, "bits", 0), t)
        elif st.event == "frame":
            upv, lov = _num(a, "upv", 1), _num(a, "lov", 1)
            seq = sm.frame(t)
            status = (STATE_BITS[sm.state] | (STATUS_UPPER_VALID if upv else 0)
                      | (STATUS_LOWER_VALID if lov else 0))
            f = fp.SensorFrame(seq, (t // 1000) & (fp.TIMESTAMP_WRAP_US - 1), _num(a, "up", 0),
                               _num(a, "lo", 0), status)
            fp.encode_can(f, node)  # a frame the rig could send
            extra = f" seq={f.seq} status={f.status}"
        else:
            session = 0
            if st.event == "cmd":
                s = a.get("s", "cur")
                session = {"cur": sm.session, "prev": prev_session, "none": 0}.get(s)
                if session is None:
                    session = int(s, 0)
                msg: fp.Message = fp.CoilCommand(_num(a, "c", 0), _num(a, "ans", 0),
                                                 _num(a, "up", 0), _num(a, "lo", 0),
                                                 bool(_num(a, "en", 1)))
            else:
                if st.event in _CONTROL_EVENTS:
                    op = _CONTROL_EVENTS[st.event]
                    arg = {"version": _num(a, "v", fp.PROTOCOL_VERSION_MAJOR << 8),
                           "arm": _num(a, "tag", 1), "watchdog": _num(a, "ms", 0)}.get(
                               st.event, 0)
                elif st.event in ("op", "bad"):
                    op, arg = _num(a, "code", 1), _num(a, "arg", 0)
                else:
                    raise ValueError(f"{path.name}:{st.line}: unknown event {st.event}")
                msg = fp.Control(ctl_counter, op, arg)
                ctl_counter = (ctl_counter + 1) & 0xF
            arb, payload = fp.encode_can(msg, node, session)
            if st.event == "bad":
                payload = bytes((payload[0] ^ 1,)) + payload[1:]
            verdict, reply = can_feed(sm, rx, arb, payload, bool(_num(a, "sensor", 1)), t)
            extra = f" rx={verdict}"
            if st.event == "cmd" and verdict == "ok":
                extra += f" cmd={sm.last_command}"
            if reply is not None:
                extra += f" result={fp.Result(reply.result).name} value={reply.value}"
        up, lo = (sm.upper_mv, sm.lower_mv) if sm.armed else (0, 0)
        obs = (f"{st.number} t={st.t_us} {st.event} | state={sm.state.name} "
               f"faults=0x{sm.faults:02x} session={sm.session} owner={sm.owner_tag} "
               f"wd={sm.watchdog_ms} missed={sm.missed_commands} trips={sm.watchdog_trips} "
               f"stale={sm.stale_commands} unsup={sm.unsupported} out={up},{lo}{extra}")
        res.observations.append(obs)
        have = obs.split(" | ", 1)[1].split()
        for k, v in st.expect.items():
            if f"{k}={v}" not in have:
                res.mismatches.append(f"{path.name}:{st.line} step {st.number}: expected "
                                      f"{k}={v} in: {obs}")
        if sm.session != seen_session:
            prev_session = seen_session or prev_session
            seen_session = sm.session
    return res
