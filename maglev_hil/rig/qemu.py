"""`maglev-hil rig --qemu`: the rig firmware of firmware/ on QEMU's Cortex-M4 board
(mps2-an386), its UART on a pty, with the simulated rig (Table I) as its sensor and coils.

Builds the image with the project's own Makefile (Debian's gcc-arm-none-eabi and
libnewlib-arm-none-eabi; `tools/setup_test_packages.sh`), starts qemu-system-arm with
``-serial pty``, holds the pty's slave open (QEMU drops what it sends while no one has the
pty open, and notices a host that opens it only up to a second later: a host's first
GetVersion would go unanswered) and prints its path on stdout, as `rig --pty` does. The
period is the firmware's build-time FW_PERIOD_US; the boot epoch, the sensor's seed and
the simulated rig's parameters (the plant config: Table I or another, its coil lag, force,
initial state and sensor) are written into the board's memory at reset (`-device loader`),
where a real board keeps its non-volatile configuration. docs/firmware.md.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import struct
import subprocess
import termios
import time
import tty
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from maglev_hil.config import PlantConfig

#: firmware/ of this checkout (the package is used from its source tree)
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
#: where the board reads its boot epoch, seed and rig (firmware/board/mps2_an386/board.c)
NV_BOOT_EPOCH, NV_SEED, NV_SIM = 0x000FFFF0, 0x000FFFF4, 0x000FFF00
SIM_NV_MAGIC = 0x504D4953
#: firmware/sim/sim_plant.h's sim_params: 15 floats, delay_samples, seed
_SIM_PARAMS = struct.Struct("<15fB3xI")
SYSCLK_HZ = 25_000_000
_PTY_LINE = re.compile(r"char device redirected to (/dev/\S+)")
PACKAGES = {"arm-none-eabi-gcc": "gcc-arm-none-eabi (and libnewlib-arm-none-eabi)",
            "qemu-system-arm": "qemu-system-arm", "make": "make"}
START_S = 10.0


class QemuError(RuntimeError):
    """The firmware could not be built or QEMU not started (one line); `status`: the exit
    status it means (2: a missing tool, 4: QEMU failed)."""

    def __init__(self, message: str, status: int = 4) -> None:
        super().__init__(message)
        self.status = status


def missing_tools() -> list[str]:
    """The Debian packages of the tools not on PATH."""
    return [pkg for tool, pkg in PACKAGES.items() if shutil.which(tool) is None]


def build_dir(period_us: int, watchdog_ms: int, build: Path | None = None) -> Path:
    """The Makefile's output directory of this build (its B)."""
    return (build or FIRMWARE_DIR / "build") / f"p{period_us}-w{watchdog_ms}-s1"


def build(period_us: int, watchdog_ms: int, target: str = "fw.elf",
          build_root: Path | None = None) -> Path:
    """make the firmware (up to date: nothing rebuilt); the image's path."""
    missing = missing_tools()
    if missing:
        raise QemuError("the firmware needs the Debian packages " + ", ".join(missing)
                        + " (tools/setup_test_packages.sh installs them)", 2)
    if not (FIRMWARE_DIR / "Makefile").is_file():
        raise QemuError(f"no firmware tree at {FIRMWARE_DIR} (a source checkout has it)", 2)
    out = build_dir(period_us, watchdog_ms, build_root)
    root = build_root or FIRMWARE_DIR / "build"
    cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), f"PERIOD_US={period_us}",
           f"WATCHDOG_MS={watchdog_ms}", f"BUILD={root}", f"{out}/{target}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).splitlines()
        first = next((ln for ln in lines if "error" in ln.lower()), lines[0] if lines else "")
        raise QemuError(f"building the firmware failed: {first[:200]}")
    return out / target


def period_us_of(period_s: float) -> int:
    """The firmware's tick in whole microseconds; SysTick's 24-bit reload bounds it."""
    us = round(period_s * 1e6)
    if abs(us - period_s * 1e6) > 1e-6 or not 1 <= us * (SYSCLK_HZ // 1_000_000) <= 1 << 24:
        raise QemuError(f"--rate-hz: the firmware's tick is a whole number of microseconds "
                        f"up to {(1 << 24) // (SYSCLK_HZ // 1_000_000)} us, not "
                        f"{period_s * 1e6:g} us", 2)
    return us


def sim_words(plant: PlantConfig, noise_std_m: float | None) -> list[int]:
    """The simulated rig's parameters as the board reads them: the magic, then sim_params
    in 32-bit little-endian words."""
    p, sensor = plant.params, plant.sensor
    packed = _SIM_PARAMS.pack(
        p.m_kg, p.mu, p.g0_mps2, p.a, p.b_m, p.xi_star_m,
        1.0 if p.gap_sign == "paper" else -1.0, p.u_min, p.u_max, plant.coil_tau_s,
        plant.force_n, plant.x0[0], plant.x0[1],
        sensor.noise_std_m if noise_std_m is None else noise_std_m, sensor.quantization_m,
        sensor.delay_samples, 0)
    return [SIM_NV_MAGIC, *struct.unpack(f"<{len(packed) // 4}I", packed)]


def qemu_command(elf: Path, boot_epoch: int, seed: int, plant: PlantConfig,
                 noise_std_m: float | None = None) -> list[str]:
    words = [(NV_BOOT_EPOCH, boot_epoch), (NV_SEED, seed + 1),
             *((NV_SIM + 4 * i, w) for i, w in enumerate(sim_words(plant, noise_std_m)))]
    loaders = [a for addr, w in words
               for a in ("-device", f"loader,addr={addr:#x},data={w:#x},data-len=4")]
    return ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none",
            "-serial", "pty", "-kernel", str(elf), *loaders]


def _realtime(priority: int | None, cpu: int | None) -> Callable[[], None]:
    """QEMU's threads (its main loop moves the UART's bytes, the vCPU runs the firmware)
    inherit the policy: set in the child before exec, quietly where not permitted."""

    def pre() -> None:
        if priority is not None:
            with contextlib.suppress(AttributeError, OSError, ValueError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        if cpu is not None:
            with contextlib.suppress(AttributeError, OSError, ValueError):
                os.sched_setaffinity(0, {cpu})

    return pre


def start(command: list[str], priority: int | None,
          cpu: int | None) -> tuple[subprocess.Popen[str], str]:
    """QEMU started; (the process, its pty's path)."""
    proc = subprocess.Popen(command, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=_realtime(priority, cpu))
    assert proc.stdout is not None
    deadline = time.monotonic() + START_S
    seen: list[str] = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line.strip())
        m = _PTY_LINE.search(line)
        if m:
            return proc, m.group(1)
    stop(proc)
    raise QemuError("qemu-system-arm did not give a pty: " + (" ".join(seen)[:200] or
                                                                f"exit {proc.returncode}"))


def stop(proc: subprocess.Popen[Any]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def hold(path: str) -> int:
    """The pty's slave opened raw and kept open for the run (see the module's docstring)."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    return fd


def await_firmware(fd: int, timeout_s: float = START_S) -> None:
    """Return once the firmware's first bytes (it sends a SensorFrame every tick, in every
    state) come through the held pty, its input then discarded: QEMU notices the held pty
    up to a second after it is opened and the board boots after that, so a host given the
    path at once could send its GetVersion (3 tries of 20 ms) into nothing (measured: 5 of
    10 runs of 3 s at 500 Hz beside a busy process). QemuError when nothing comes."""
    import select

    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            try:
                if os.read(fd, 4096):
                    termios.tcflush(fd, termios.TCIFLUSH)
                    return
            except BlockingIOError:
                continue
    raise QemuError(f"the firmware in QEMU sent nothing within {timeout_s:g} s")


def run(period_s: float, watchdog_ms: int, boot_epoch: int, seed: int, plant: PlantConfig,
        noise_std_m: float | None, duration_s: float | None, priority: int | None,
        cpu: int | None, say: Callable[[str], None]) -> int:
    """The whole command: build, start, print the pty, run until SIGINT/SIGTERM, the
    duration or QEMU's end. 0, or QemuError."""
    elf = build(period_us_of(period_s), watchdog_ms)
    proc, path = start(qemu_command(elf, boot_epoch, seed, plant, noise_std_m), priority, cpu)
    stopping = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    fd = -1
    try:
        fd = hold(path)
        await_firmware(fd)
        try:
            policy = os.sched_getscheduler(proc.pid)
        except OSError:
            policy = -1
        say(f"qemu-system-arm mps2-an386, {elf.relative_to(FIRMWARE_DIR.parent)}, "
            f"{1.0 / period_s:g} Hz, watchdog {watchdog_ms} ms, "
            + ("SCHED_FIFO" if policy == os.SCHED_FIFO else "not real-time")
            + (f" on CPU {cpu}" if cpu is not None else ""))
        print(path, flush=True)
        end = None if duration_s is None else time.monotonic() + duration_s
        while not stopping and proc.poll() is None and (end is None or time.monotonic() < end):
            time.sleep(0.05)
        if proc.poll() is not None and not stopping:
            raise QemuError(f"qemu-system-arm ended on its own (exit {proc.returncode})")
    finally:
        stop(proc)
        if fd >= 0:
            os.close(fd)
        for s, h in old.items():
            signal.signal(s, h)
    return 0


