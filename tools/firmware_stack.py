"""The firmware's worst stack depth, from GCC's own per-function figures and call graph.

`make -C firmware` compiles every firmware object with ``-fstack-usage
-fcallgraph-info=su``: one ``.ci`` file per object (VCG: a node per function with its
frame in bytes, an edge per call). This walks the graph from each entry point (the reset
handler's ``main`` and each interrupt handler) and adds, for the interrupts that can nest
(three priority levels here), their own depth plus the exception frame the core stacks for
each (104 bytes with the FPU's context). Recursion, an indirect call or a dynamic frame
makes a bound impossible: each is reported, never guessed.

    python tools/firmware_stack.py          # the 1 kHz build (made if needed)
    python tools/firmware_stack.py --objects DIR --json   # a build's object directory
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from functools import cache
from pathlib import Path

from tool_args import OneLineParser

#: routines of newlib-nano and libgcc the graph names but has no figure for (not compiled
#: here): their frames read from their disassembly (arm-none-eabi-objdump -d fw.elf; GCC
#: 12.2, newlib 4.3): memset pushes 3 registers, memmove 4, memcpy none (16 allowed);
#: __aeabi_uldivmod and __aeabi_ldivmod 16 bytes and their callee __udivmoddi4 8 registers,
#: 48 in all
LIBRARY_FRAMES = {"memset": 12, "memcpy": 16, "memmove": 16, "__aeabi_uldivmod": 48,
                  "__aeabi_ldivmod": 48}
#: the Cortex-M4F's exception entry with the FPU's context (lazy stacking reserves it)
EXCEPTION_FRAME = 104
THREAD_ENTRY = "main"
INTERRUPTS = ("SysTick_Handler", "UART0RX_Handler", "UART0TX_Handler")

_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"\\n(\d+) bytes \((static|dynamic[^)]*)\)")


def read_graph(obj_dir: Path) -> tuple[dict[str, int], dict[str, set[str]], list[str]]:
    """(frame bytes per function, callees per function, problems) of every .ci file."""
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    problems: list[str] = []
    files = sorted(obj_dir.glob("*.ci"))
    if not files:
        raise FileNotFoundError(f"no .ci files in {obj_dir} (built with -fcallgraph-info=su?)")
    for ci in files:
        text = ci.read_text()
        for name, label in _NODE.findall(text):
            m = _FRAME.search(label)
            if m:
                frames[name] = int(m.group(1))
                if m.group(2) != "static":
                    problems.append(f"{name}: a {m.group(2)} frame")
        for src, dst in _EDGE.findall(text):
            calls.setdefault(src, set()).add(dst)
            if dst == "__indirect_call":
                problems.append(f"{src}: an indirect call")
    return frames, calls, problems


def depth(entry: str, frames: dict[str, int], calls: dict[str, set[str]]) -> tuple[int, list[str]]:
    """The deepest path from entry: (bytes, the path)."""

    @cache
    def walk(fn: str, on_path: frozenset[str]) -> tuple[int, tuple[str, ...]]:
        if fn in on_path:
            raise ValueError(f"recursion through {fn}")
        if fn in frames:
            own = frames[fn]
        elif fn in LIBRARY_FRAMES:
            own = LIBRARY_FRAMES[fn]
        else:
            raise ValueError(f"{fn}: no stack figure (not compiled with -fstack-usage)")
        best: tuple[int, tuple[str, ...]] = (0, ())
        for callee in sorted(calls.get(fn, ())):
            best = max(best, walk(callee, on_path | {fn}))
        return own + best[0], (fn, *best[1])

    total, path = walk(entry, frozenset())
    return total, list(path)


def report(obj_dir: Path) -> dict:
    """The thread's and each interrupt's depth, and the worst case: the thread plus every
    interrupt nested (each at its own priority), with an exception frame each."""
    frames, calls, problems = read_graph(obj_dir)
    if problems:
        raise ValueError("; ".join(problems))
    thread, thread_path = depth(THREAD_ENTRY, frames, calls)
    irqs = {name: depth(name, frames, calls) for name in INTERRUPTS}
    worst = thread + sum(d + EXCEPTION_FRAME for d, _ in irqs.values())
    return {"thread_bytes": thread, "thread_path": thread_path,
            "interrupt_bytes": {k: v[0] for k, v in irqs.items()},
            "exception_frame_bytes": EXCEPTION_FRAME, "worst_bytes": worst}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", type=Path, default=None,
                    help="a firmware build's object directory (default: make the 1 kHz "
                         "build, firmware/build/p1000-w5-s1/fw)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        objects = args.objects
        if objects is None:
            from maglev_hil.rig.qemu import QemuError, build

            try:
                objects = build(1000, 5).parent / "fw"
            except QemuError as exc:
                print(f"firmware_stack: {exc}", file=sys.stderr)
                return 2
        r = report(objects)
    except (OSError, ValueError) as exc:
        print(f"firmware_stack: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r))
    else:
        print(f"worst stack depth: {r['worst_bytes']} bytes (thread {r['thread_bytes']}: "
              f"{' > '.join(r['thread_path'])}; interrupts "
              + ", ".join(f"{k} {v}" for k, v in r["interrupt_bytes"].items())
              + f"; {r['exception_frame_bytes']} bytes per exception frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
