"""The rig process (`maglev-hil rig --pty`) with either firmware, driven by one scripted host
built on firmware_protocol alone: the overvoltage limit (`--overvoltage-v`, SPEC §5) and the
real-time set-up (`--rt`), the Python rig and the C rig observed alike.

Timing: the rig runs at 20 Hz, so a command stays fresh for 4 frames (200 ms) and the host
asks for the 250 ms watchdog; a stall of this shared machine shorter than that changes
nothing. Every verdict is read from the rig's own replies: a GetVersion sent after a command
is answered after the command was handled (one byte stream, in order), with the state and
the faults it left.
"""

from __future__ import annotations

import os
import re
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from rig_helpers import PY, error_lines, rig_process

import firmware_protocol as fp
from firmware_protocol.handshake import make_arm_request, make_version_request
from firmware_protocol.serial_mapping import StreamDecoder, encode_serial
from maglev_hil.realtime import default_cpu, rig_cpu

FIRMWARES = ["python", pytest.param("c", marks=pytest.mark.skipif(
    shutil.which("gcc") is None, reason="the C rig needs gcc"))]
RATE = ["--rate-hz", "20"]
TIMEOUT_S = 10.0


class ScriptedHost:
    """The host's end of a rig pty: requests out, every message in, nothing else."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        self.dec = StreamDecoder()
        self.session = 0
        self.frame_seq: int | None = None
        self.limits: fp.StatusLimits | None = None
        self.summary: fp.StatusSummary | None = None
        self._counter = 0
        self._tag = 0

    def close(self) -> None:
        os.close(self.fd)

    def _pump(self, deadline: float) -> list[fp.Message]:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select((self.fd,), (), (), left)[0]:
            return []
        msgs = self.dec.feed(os.read(self.fd, 4096), time.monotonic_ns())
        for m in msgs:
            if isinstance(m, fp.SensorFrame):
                self.frame_seq = m.seq
            elif isinstance(m, fp.StatusLimits):
                self.limits = m
            elif isinstance(m, fp.StatusSummary):
                self.summary = m
        return msgs

    def wait_for(self, kind: type, **fields: Any) -> Any:
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline:
            for m in self._pump(deadline):
                if isinstance(m, kind) and all(getattr(m, k) == v for k, v in fields.items()):
                    return m
        raise AssertionError(f"no {kind.__name__} {fields} within {TIMEOUT_S:g} s")

    def control(self, opcode: int, arg: int = 0) -> fp.ControlReply:
        self._tag = (self._tag + 1) & 0xF
        os.write(self.fd, encode_serial(fp.Control(self._tag, opcode, arg)))
        return self.wait_for(fp.ControlReply, counter=self._tag, opcode=opcode)

    def command(self, upper_mv: int, lower_mv: int, enable: bool = True) -> fp.ControlReply:
        """A CoilCommand answering the newest frame, then the state it left (a GetVersion's
        reply: handled after it)."""
        if self.frame_seq is None:
            self.wait_for(fp.SensorFrame)
        self._pump(time.monotonic())  # the newest frame that is here now
        assert self.frame_seq is not None
        cmd = fp.CoilCommand(self._counter, self.frame_seq, upper_mv, lower_mv, enable)
        self._counter = (self._counter + 1) & 0xF
        os.write(self.fd, encode_serial(cmd, self.session))
        self._tag = (self._tag + 1) & 0xF
        os.write(self.fd, encode_serial(make_version_request(self._tag)))
        return self.wait_for(fp.ControlReply, counter=self._tag,
                             opcode=fp.Opcode.GET_VERSION)


def _state(reply: fp.ControlReply) -> tuple[str, int]:
    return fp.RigState(reply.state).name, reply.faults


def _exchange(path: str) -> dict[str, Any]:
    """The one scripted exchange: connect, read the limit, arm, then commands at the limit,
    far beyond it but disabled, and just beyond it; what the rig said to each."""
    host = ScriptedHost(path)
    try:
        seen: dict[str, Any] = {}
        seen["version"] = fp.Result(host.control(fp.Opcode.GET_VERSION,
                                                 2 << 8 | 0).result).name
        host.wait_for(fp.StatusLimits)
        assert host.limits is not None
        seen["page5_overvoltage_mv"] = host.limits.overvoltage_mv
        wd = host.control(fp.Opcode.SET_WATCHDOG, 250)
        seen["watchdog"] = (fp.Result(wd.result).name, wd.value)
        host.wait_for(fp.SensorFrame)
        host._tag = (host._tag + 1) & 0xF
        os.write(host.fd, encode_serial(make_arm_request(host._tag, 0x1234)))
        arm = host.wait_for(fp.ControlReply, counter=host._tag, opcode=fp.Opcode.ARM)
        seen["arm"] = fp.Result(arm.result).name
        host.session = arm.value
        seen["at_limit"] = _state(host.command(5000, -5000))
        seen["beyond_disabled"] = _state(host.command(30000, -30000, enable=False))
        seen["beyond"] = _state(host.command(0, -5001))
        seen["frame_after"] = host.wait_for(fp.SensorFrame).faulted
        page0 = host.wait_for(fp.StatusSummary)
        seen["page0"] = (fp.RigState(page0.state).name, page0.faults)
        rearm = host.control(fp.Opcode.ARM, 0x1234)
        seen["rearm"] = (fp.Result(rearm.result).name, *_state(rearm))
        host.control(fp.Opcode.DISARM)
        return seen
    finally:
        host.close()


#: What SPEC §5 says of each step, with a 5 V limit and with none.
EXPECTED = {
    5.0: {"page5_overvoltage_mv": 5000, "at_limit": ("ARMED", 0),
          "beyond_disabled": ("ARMED", 0), "beyond": ("FAULTED", int(fp.Fault.OVERVOLTAGE)),
          "frame_after": True, "page0": ("FAULTED", int(fp.Fault.OVERVOLTAGE)),
          "rearm": ("REFUSED", "FAULTED", int(fp.Fault.OVERVOLTAGE))},
    None: {"page5_overvoltage_mv": fp.OVERVOLTAGE_NONE, "at_limit": ("ARMED", 0),
           "beyond_disabled": ("ARMED", 0), "beyond": ("ARMED", 0), "frame_after": False,
           "page0": ("ARMED", 0), "rearm": ("OK", "ARMED", 0)},
}


@pytest.mark.parametrize("limit", [5.0, None])
def test_both_firmwares_apply_the_overvoltage_limit_as_spec_says(limit, resting_rig_plant):
    """A command beyond the limit on either coil latches OVERVOLTAGE (FAULTED, the session
    ended); one at the limit, or a disabled one, does not; no limit: none of them does. The
    Python rig and the C rig answer the same exchange alike, reply for reply."""
    args = [*RATE, "--plant", str(resting_rig_plant), "--no-rt"]
    if limit is not None:
        args += ["--overvoltage-v", f"{limit:g}"]
    seen = {}
    for firmware in ("python", "c") if shutil.which("gcc") else ("python",):
        with rig_process(["--pty", "--firmware", firmware, *args]) as rp:
            seen[firmware] = _exchange(rp.paths[0])
            out = rp.stop()
        assert out["rig"]["overvoltage_mv"] == (None if limit is None else 5000)
    expected = {"version": "OK", "watchdog": ("OK", 250), "arm": "OK", **EXPECTED[limit]}
    for firmware, s in seen.items():
        assert s == expected, firmware
    assert len(set(map(repr, seen.values()))) == 1


@pytest.mark.parametrize("text", ["0", "32.768", "-1", "nan", "five"])
def test_a_bad_overvoltage_limit_is_one_line_and_exit_2(text):
    proc = subprocess.run([PY, "-m", "maglev_hil", "rig", "--pty", "--overvoltage-v", text],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = error_lines(proc.stderr)
    assert "--overvoltage-v" in line and "Traceback" not in proc.stderr


_RT_LINE = re.compile(r"rt(?: \(plant\))?: "
                      r"(SCHED_FIFO|affinity|mlockall|timer slack|cpu_dma_latency|gc): "
                      r"(done|not permitted) \((.*)\)")


def _rt_steps(stderr: str, prefix: str) -> dict[str, tuple[str, str]]:
    steps = {}
    for line in stderr.splitlines():
        if line.startswith(prefix + ": "):
            m = _RT_LINE.fullmatch(line)
            assert m, line
            steps[m[1]] = (m[2], m[3])
    return steps


def _children(pid: int) -> list[int]:
    kids = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            kids += [int(k) for k in f.read().split()]
    return kids


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_the_rig_takes_the_hosts_real_time_set_up_on_a_cpu_of_its_own(firmware,
                                                                      resting_rig_plant):
    """One rt: line per step, worded as the host's; each step done is in force in the
    process that runs the rig's clock (the C harness, and its plant one priority below);
    the CPU is not the one the host's --rt takes when there is another."""
    want_cpu = rig_cpu()
    if len(os.sched_getaffinity(0)) > 1:
        assert want_cpu != default_cpu()
    with rig_process(["--pty", "--firmware", firmware, "--plant", str(resting_rig_plant),
                      "--rt-priority", "30"]) as rp:
        host = ScriptedHost(rp.paths[0])  # the set-up is done before the path is printed
        try:
            host.wait_for(fp.SensorFrame)
            clock = [rp.proc.pid]
            if firmware == "c":
                kids = _children(rp.proc.pid)
                plant = [k for k in kids
                         if b"plant_pipe" in Path(f"/proc/{k}/cmdline").read_bytes()]
                clock = [k for k in kids if k not in plant]
                assert len(clock) == 1 and len(plant) == 1
            procs = {"rt": (clock[0], 30)}
            if firmware == "c":
                procs["rt (plant)"] = (plant[0], 29)
            policies = {p: (os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority,
                            os.sched_getaffinity(pid)) for p, (pid, _) in procs.items()}
            with open(f"/proc/{clock[0]}/status") as f:
                locked_kb = int(re.search(r"VmLck:\s+(\d+)", f.read())[1])  # type: ignore[index]
        finally:
            host.close()
        out = rp.stop()
    for prefix, (_, priority) in procs.items():
        steps = _rt_steps(rp.stderr, prefix)
        assert {"SCHED_FIFO", "affinity", "mlockall", "timer slack"} <= set(steps), rp.stderr
        policy, prio, cpus = policies[prefix]
        if steps["SCHED_FIFO"][0] == "done":
            assert steps["SCHED_FIFO"][1] == f"priority {priority}"
            assert (policy, prio) == (os.SCHED_FIFO, priority)
        else:
            assert policy != os.SCHED_FIFO
        if steps["affinity"][0] == "done":
            assert steps["affinity"][1] == f"CPU {want_cpu}" and cpus == {want_cpu}
        if prefix == "rt" and steps["mlockall"][0] == "done":
            assert locked_kb > 0
    if firmware == "python":
        assert [s["step"] for s in out["realtime"]][:4] == ["SCHED_FIFO", "affinity",
                                                             "mlockall", "timer slack"]


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_no_rt_means_no_set_up_and_no_rt_lines(firmware, resting_rig_plant):
    with rig_process(["--pty", "--firmware", firmware, "--plant", str(resting_rig_plant),
                      "--no-rt", "--duration", "0.2"]) as rp:
        rp.proc.wait(60)
        rp.stop()
    assert "rt" not in {ln.split(":")[0].split(" ")[0] for ln in rp.stderr.splitlines()}
