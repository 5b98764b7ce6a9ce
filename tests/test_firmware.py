"""The rig firmware on a Cortex-M4 (firmware/, docs/firmware.md), built with Debian's
arm-none-eabi toolchain and run on QEMU's mps2-an386: the shared scenarios replayed on the
emulated M4 (the same observation lines as the Python rig and the POSIX harness), the
image's size, stack and link map, the instructions per tick, the simulated rig's plant
against the Python one, and the host's loop closed over a pty through QEMU's UART beside
the same run against the Python rig.

The toolchain is part of the set-up (tools/setup_test_packages.sh, run by the
README's test command): where it is missing these tests fail, naming the packages.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import protocol_scenario
import pytest
from protocol_helpers import PROTO_DIR, ROOT

from maglev_hil.plant import PlantParams, advance_rig
from maglev_hil.rig import qemu

sys.path.insert(0, str(ROOT / "tools"))
import bench_qemu_loop  # noqa: E402
import firmware_stack  # noqa: E402
import fuzz_protocol  # noqa: E402

SCENARIOS = sorted((PROTO_DIR / "scenarios").glob("*.txt"))
QEMU = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none",
        "-serial", "none"]
#: a 168 MHz Cortex-M4's cycles in one 1 ms tick
BUDGET_CYCLES = 168_000


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The firmware, the harness and the bench, 1 kHz, built into a fresh directory."""
    missing = qemu.missing_tools()
    if missing:
        pytest.fail("the firmware tests need " + ", ".join(missing)
                    + ": run tools/setup_test_packages.sh", pytrace=False)
    root = tmp_path_factory.mktemp("fw")
    subprocess.run(["make", "-s", "-j2", "-C", str(qemu.FIRMWARE_DIR), f"BUILD={root}",
                    "PERIOD_US=1000", "WATCHDOG_MS=5"], check=True)
    return qemu.build_dir(1000, 5, root)


def _semihosted(elf: Path, *args: str, icount: bool = False) -> subprocess.CompletedProcess:
    cfg = ",".join(["enable=on", "target=native", *(f"arg={a}" for a in args)])
    return subprocess.run([*QEMU, *(["-icount", "shift=0"] if icount else []),
                           "-semihosting-config", cfg, "-kernel", str(elf)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_scenarios_on_the_emulated_m4_match_the_python_rig_and_the_posix_harness(
        build: Path, tmp_path: Path, path: Path) -> None:
    """mp_harness.c compiled for the M4 (hard float, newlib over semihosting) runs the
    scenario on QEMU's Cortex-M4: every observation line is the Python rig's and the
    POSIX build's."""
    m4 = _semihosted(build / "harness.elf", "mp_harness", "scenario",
                     str(path.relative_to(ROOT)))
    assert m4.returncode == 0, m4.stdout[-2000:]
    m4_lines = m4.stdout.splitlines()
    posix = subprocess.run([str(fuzz_protocol.build_harness(tmp_path)),
                            "scenario", str(path)], capture_output=True, text=True,
                           timeout=60).stdout.splitlines()
    py = protocol_scenario.run(path)
    assert m4_lines[-1].endswith(" 0 mismatches"), m4_lines[-1]
    assert py.mismatches == [] and len(py.observations) > 20
    assert m4_lines[:-1] == py.observations
    assert m4_lines == posix


def _symbols(elf: Path) -> set[str]:
    out = subprocess.run(["arm-none-eabi-nm", "--defined-only", str(elf)], check=True,
                         capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def test_the_image_has_no_heap_no_stdio_and_no_double_precision(build: Path) -> None:
    symbols = _symbols(build / "fw.elf")
    assert {"main", "fw_rig_tick", "mp_rig_stream_feed", "sim_measure"} <= symbols
    heap_or_stdio = {s for s in symbols if re.fullmatch(
        r"_?(malloc|free|calloc|realloc|_sbrk|sbrk|_malloc_r|_free_r|\w*printf\w*|puts|"
        r"putchar|fputs|fwrite|_write|__sinit|_impure_ptr)", s)}
    assert heap_or_stdio == set()
    # software double arithmetic would link libgcc's __aeabi_d* / __*df3 helpers
    assert {s for s in symbols if re.match(r"__aeabi_[dfl]2d|__aeabi_d|__\w+df\d", s)} == set()
    mapped = (build / "fw.map").read_text()
    kept = mapped.split("Linker script and memory map", 1)[1]
    assert not re.search(r"\b(malloc|_sbrk|printf|free)\b", kept)
    # the hard-float ABI and the proof of no double: the flags the objects were built with
    flags = subprocess.run(["make", "-n", "-C", str(qemu.FIRMWARE_DIR), "-B",
                            f"BUILD={build.parent}", f"{build}/fw/fw_rig.o"],
                           capture_output=True, text=True, check=True).stdout
    for flag in ("-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Wdouble-promotion", "-Werror"):
        assert flag in flags


def test_the_image_fits_and_its_worst_stack_is_bounded(build: Path) -> None:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(build / "fw.elf")], check=True,
                         capture_output=True, text=True).stdout
    sections = {p[0]: int(p[1]) for p in (ln.split() for ln in out.splitlines())
                if len(p) == 3 and p[1].isdigit()}
    flash = sections[".text"] + sections.get(".data", 0) + sections.get(".ARM.exidx", 0)
    ram = sections.get(".data", 0) + sections[".bss"]
    assert flash < 16 * 1024  # 9.8 KiB measured (GCC 12.2, -O2)
    assert ram < 4 * 1024 and sections[".stack"] == 4096  # 1.2 KiB of state
    stack = firmware_stack.report(build / "fw")
    assert stack["thread_path"][:2] == ["main", "fw_rig_tick"]
    assert 200 < stack["worst_bytes"] < 1024 < sections[".stack"]  # 784 bytes measured


def test_instructions_per_tick_on_the_m4_are_a_small_part_of_a_168_mhz_budget(
        build: Path) -> None:
    """-icount shift=0: one instruction = 1 ns of virtual time; the bench times each tick
    with SysTick and calibrates itself on a loop of 20,000 instructions."""
    run = _semihosted(build / "bench.elf", icount=True)
    text = run.stdout + run.stderr  # SYS_WRITE0 is QEMU's semihosting console: stderr
    f = dict(zip(*[iter(text.split())] * 2, strict=True))
    assert run.returncode == 0 and f.get("calib_20000") == "20000", text
    assert f["state"] == "1" and f["missed"] == "0"  # armed, every command fresh
    mean, worst, status = int(f["insns_mean"]), int(f["insns_max"]), int(f["insns_status"])
    assert 1_000 < mean < 1.5 * mean < status <= worst < BUDGET_CYCLES // 10  # 4.8k, 9.6k
    assert worst - status <= 40 * 2  # the worst tick is one with the Status pages


def test_the_simulated_rigs_plant_in_single_precision_follows_the_python_plant(
        tmp_path: Path) -> None:
    exe = tmp_path / "sim_check"
    fw = qemu.FIRMWARE_DIR
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion",
                    "-O2", f"-I{fw / 'sim'}", str(fw / "test" / "sim_check.c"),
                    str(fw / "sim" / "sim_plant.c"), "-o", str(exe)], check=True)
    p = PlantParams()
    k = {"inv_ma": 1 / (p.m_kg * p.a), "gap0": p.gap0_m, "sign": 1.0, "mu": p.mu,
         "g0": p.g0_mps2, "accel": 0.0}
    steps = [(0, 0.5), (2_000, 0.05), (20_000, 0.0), (35_000, 0.03), (50_000, 0.0)]
    for tau in (0.0, 0.002):
        lines = [f"{t} {u}" + (f" {tau}" if i == 0 else "") for i, (t, u) in enumerate(steps)]
        out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True,
                             text=True, check=True).stdout.split("\n")
        x1, x2, ue = -5e-3, 0.0, 0.0
        for (t0, u), (t1, _), line in zip(steps, steps[1:], out[1:], strict=False):
            n = (t1 - t0) // 250
            x1, x2, ue = advance_rig(x1, x2, ue, u, (t1 - t0) * 1e-6, tau=tau, substeps=n,
                                     **k)
            t, c1, c2 = line.split()
            assert int(t) == t1
            assert abs(float(c1) - x1) < 2e-7 and abs(float(c2) - x2) < 2e-5, (tau, t1)
        assert x1 > 5e-3  # the disc was lifted: the comparison covers flight


def test_the_host_closes_the_loop_through_qemu(tmp_path: Path) -> None:
    """The main job over the pty against `maglev-hil rig --qemu`, 3 s at 500 Hz, with the
    shared machine's watchdog, sensor timeout and reply timeout: a 12-byte command takes
    ~0.5 ms through QEMU's UART, so at 1 kHz a loaded machine lands one in ten in the tick
    after the next (docs/firmware.md); at 500 Hz it lands in its own, and the default
    controller's pre-arm check passes at 2 ms. The run completes and lifts the disc from its
    support into the settling band, and holds it there. What depends on this machine's
    timing (the rise time and the integrated error beside the Python rig's, the cycles a
    stall skipped) is tools/bench_qemu_loop.py's to measure, not this test's to assert; the
    firmware's plant against the Python model is the test above, step by step."""
    if qemu.missing_tools():
        pytest.fail("needs " + ", ".join(qemu.missing_tools()), pytrace=False)
    q = bench_qemu_loop.one_run("qemu", 500.0, 3.0, 0, tmp_path)
    assert q["status"] == 0, (q["error"], q)
    assert q["settling_s"] is not None and q["final_abs_x1_um"] < 500.0, q


def test_the_same_firmware_with_the_posix_hal_serves_the_host_over_a_pty(
        tmp_path: Path) -> None:
    """fw_rig.c and the simulated rig built for the host with firmware/posix/ (a pty for
    the UART, CLOCK_MONOTONIC for SysTick): the host's handshake, its checks of every frame
    and the Status pages for 1 s of a dry run (never armed, so no stall of this machine
    decides it): the boot epoch given on its command line, the firmware's version, no
    refused frame either way."""
    subprocess.run(["make", "-s", "-C", str(qemu.FIRMWARE_DIR), f"BUILD={tmp_path}",
                    "PERIOD_US=1000", "posix"], check=True)
    exe = qemu.build_dir(1000, 5, tmp_path) / "fw_posix"
    rig = subprocess.Popen([str(exe), "1000", "250", "777", "0"], stdout=subprocess.PIPE,
                           text=True)
    try:
        assert rig.stdout is not None
        port = rig.stdout.readline().strip()
        host = subprocess.run([sys.executable, "-m", "maglev_hil", "--transport", "serial",
                               "--port", port, "--watchdog-ms", "250", "--safety",
                               "shared-machine", "--dry-run", "--duration", "1", "--json"],
                              capture_output=True, text=True, timeout=60, cwd=ROOT)
    finally:
        rig.terminate()
        assert rig.wait(10) == 0  # SIGTERM: a clean end
    assert host.returncode == 0, host.stderr
    out = json.loads(host.stdout)
    status = out["rig"]["status"]
    assert status["boot_epoch"] == 777 and (status["fw_major"], status["fw_minor"]) == (0, 1)
    assert status["state"] == 0 and status["bad_crc"] == status["bad_length"] == 0
    assert out["link"]["bad_frames"] == {} and out["link"]["frames_in"] > 500


@pytest.mark.parametrize(("extra", "says"), [
    (["--json"], "--json is not offered by --qemu"),
    (["--inject", "stuck@5"], "--inject is not offered by --qemu"),
    (["--rate-hz", "3"], "a whole number of microseconds"),
    (["--firmware", "c"], "--firmware c is not offered by --qemu"),
])
def test_rig_qemu_refuses_what_it_cannot_do_in_one_line(extra: list[str], says: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "maglev_hil", "rig", "--qemu", *extra],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("maglev-hil: error")]
    assert proc.returncode == 2 and len(lines) == 1 and says in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
