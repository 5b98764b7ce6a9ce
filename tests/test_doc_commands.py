"""Every command in README.md and docs/*.md runs as written (issue 14, item 6).

A command the documentation shows and the program refuses is a bug of the documentation
(or of the program); this test finds both by running every documented command, as a user
would, and checking the exit status the documentation gives it.

What counts as a command (the rule):

* every line of a fenced ```sh block that starts with `maglev-hil`, `python -m maglev_hil`
  or `python tools/`, its trailing `# comment` stripped. A set-up line
  `pip install ... && CMD` contributes CMD (the install itself is CI's); a part that is not
  one of these programs (`python -m pytest -q`: the whole suite) is not extracted;
* every inline code span of the prose and the tables (spans may wrap lines) that starts
  with one of these programs and is complete. Not complete, so skipped:
  - a usage synopsis: a placeholder in capitals (FILE, DIR, N, P, ADDR, NAME, K=V ...),
    `...`, an `a|b` alternative or an `[optional]` part;
  - a name in prose: the program alone, or the program and a subcommand with at most one
    bare option (`maglev-hil metrics`, `maglev-hil simulate --from`).

The same text documented several times (in one document or in several) runs once, where it
first appears: it is the same command.

How each one runs: from a fresh copy of the checkout (the files git tracks, as a user's
clone), one copy per document, the commands of a document in document order, so that
`maglev-hil metrics run.rrd` reads the file the command before it recorded. The command
line runs verbatim in bash (globs such as `run*.rrd` included), with `maglev-hil` and
`python` on PATH running this interpreter on the copy. Only the length changes (`shorten`:
the main job's `--duration 0.3`, a tool's own options for a short run, a study's seeds and
duration), plus what a command needs on this machine (`with_what_it_needs`): a rig behind a
pty for a device, a Dask scheduler for `--scheduler`. Every emulated rig's disc, and the
virtual rig's in a real-time run that is not a drill, rests on its support (too heavy to
lift): a stall of this shared machine cannot throw it and decide the test. Commands that
cannot run on this machine at all are in CANNOT_RUN, each with its reason; a test keeps that
table to such commands.

Expected: exit status 0, or the status the document's own text gives ("a fault drill:
exits 3 at frame ~550": 3, the fault named, near that frame; OTHER_STATUS for a tool whose
--help gives another), no Traceback on stderr. Real-time runs are asserted like any other:
on the virtual rig a host stall is counted, not acted on (docs/realtime.md).

The documents run in three threads (STREAMS), README's tools apart from its other commands;
no two threads use 127.0.0.1:9876, Rerun's default port, at once.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from maglev_hil.config import DEFAULT_PLANT

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
PROGRAMS = ("maglev-hil", "python -m maglev_hil", "python tools/")

#: placeholders of a usage synopsis: CAPITALS (FILE, N, K=V, /dev/pts/N), `...`, `|`, `[`
PLACEHOLDER = re.compile(r"\.\.\.|\||\[|(?<![\w.-])[A-Z][A-Z0-9_]*(?![\w-])")
#: a command named in prose: the program, a subcommand, at most one bare option
NAME_ONLY = re.compile(r"^(maglev-hil|python -m maglev_hil)( [a-z][a-z-]*( --[a-z][a-z-]*)?)?$")
#: the documented exit status in a block's comment: "exits 3"
EXITS = re.compile(r"\bexits? (\d)\b")

MAIN_DURATION_S = "0.3"

#: each tool's own options for a short run (its --help); a documented tool missing here fails
SHORT_RUN: dict[str, dict[str, str]] = {
    # one run per watchdog mode, and no load of its own (--busy, --writers: the test does not
    # load a shared machine on purpose); --need 0, since its verdict (how many observing runs
    # a stall may end) measures this machine: the observing run's own status is the README
    # main job's, tested by its own commands
    "tools/bench_disturbance.py": {"--controller": "ppi_tuned", "--rigs": "1", "--seeds": "1",
                                   "--duration": "2.5"},
    "tools/bench_first_command.py": {"--runs": "1", "--need": "0", "--busy": "0",
                                     "--writers": "0", "--duration": MAIN_DURATION_S,
                                     "--seeds": "1"},
    "tools/bench_command_resolution.py": {"--duration": MAIN_DURATION_S, "--seeds": "0"},
    "tools/bench_identify.py": {"--rigs": "1", "--duration": "1"},
    "tools/bench_sign_family.py": {"--rigs": "1", "--seeds": "1", "--duration": "0.5",
                                   "--controller": "ppi_tuned", "--plant": "paper",
                                   "--rounds": "1"},
    "tools/bench_link.py": {"--duration": MAIN_DURATION_S},
    "tools/bench_loop.py": {"--cycles": "200", "--rounds": "1"},
    "tools/bench_protocol.py": {"--number": "1000", "--repeat": "1"},
    "tools/bench_rig_memory.py": {"--minutes": "0.05", "--sample-s": "1", "--warmup-s": "1"},
    "tools/bench_sim.py": {"--runs": "2", "--ref-runs": "1", "--duration": MAIN_DURATION_S},
    "tools/check_recording.py": {"--duration": MAIN_DURATION_S},
    "tools/fuzz_inputs.py": {"--examples": "5"},
    "tools/fuzz_protocol.py": {"--inputs": "1000"},
    "tools/bench_qemu_loop.py": {"--rounds": "1", "--rates": "500", "--duration": MAIN_DURATION_S},
    "tools/firmware_stack.py": {},
}

#: `study`: seeds and run length cut (its own --seeds, --duration: 0.2 s covers the
#: settling), and the study file replaced by the smallest packaged one, must-show (10
#: tasks, ~3 s so), since the others cost their tasks' overhead whatever their size:
#: control-study (165 tasks) ~50 s, review (88 tasks) ~9 s, even at --seeds 1 --duration
#: 0.5; what these commands show (a file by path, --out, --workers, --scheduler) is the
#: same with any study
STUDY_SHORT = {"--seeds": "1", "--duration": "0.2"}
STUDY_SUBSTITUTE = {f"configs/studies/{name}.yaml": "configs/studies/must-show.yaml"
                    for name in ("control-study", "review")}

#: `reproduce`: one seeded run per controller for Table III (the figures are all drawn)
REPRODUCE_SHORT = {"--runs": "1"}

#: what the emulated rig needs from the host on a shared machine (docs/rig.md, "Without
#: hardware": a 250 ms watchdog and the shared-machine safety config, so a stall of this
#: machine costs frames, not the run); added to a command written for a physical rig
EMULATED_RIG_HOST = {"--watchdog-ms": "250", "--safety": "shared-machine"}

#: commands this machine cannot run, and why; test_cannot_run_holds_only_kernel_can keeps
#: this table to commands that need a kernel CAN interface
CANNOT_RUN: dict[str, str] = {
    "maglev-hil --transport can --node 3": (
        "reads the ~/.canrc shown above it (socketcan, channel can0): a kernel CAN network "
        "device, which this machine has not (no can* in /sys/class/net, no modules to add "
        "vcan); the emulated rig is an slcan adapter, run by the slcan commands of "
        "docs/rig.md"),
}

#: a fault line of a disc out of where it may be (never a drill's own fault)
DISC_OUT = re.compile(r"outside (the envelope|its range)")

#: exit statuses other than 0 that a command's own documentation gives it, beyond the
#: "exits N" of a block comment
OTHER_STATUS: dict[str, tuple[int, ...]] = {
    # its --help: "Exit status: 0 when every check holds, 1 when one does not": the checks
    # are timing targets (compute p50 <= 50 us, late wake-ups <= 1.5x the bare loop's) that
    # a shared 2-CPU machine in a 200-cycle round may miss; a side that fails to run is an
    # "error:" line, asserted absent
    "python tools/bench_loop.py": (0, 1),
    # its docstring: "Exit status 0 when every rig passes every bound, 1 otherwise"; the short
    # run's one rig has a 1 s record, ten times shorter than the bounds are measured on
    "python tools/bench_identify.py": (0, 1),
}


@dataclass(frozen=True)
class Command:
    """A documented command: where it is first written, its text, the comment beside it."""

    doc: str
    line: int
    text: str
    comment: str = ""

    def __str__(self) -> str:
        return f"{self.doc}:{self.line}: {self.text}"

    @property
    def part(self) -> str:
        """The run it belongs to: its document, or README's benchmarks and tools on their
        own (they read nothing the README's other commands write, nor write what those read)."""
        if self.doc == "README.md" and self.text.startswith("python tools/"):
            return "README.md tools"
        return self.doc

    @property
    def expected(self) -> tuple[int, ...]:
        m = EXITS.search(self.comment)
        if m:
            return (int(m.group(1)),)
        return next((v for k, v in OTHER_STATUS.items()  # the tool, with any options
                     if self.text == k or self.text.startswith(k + " ")), (0,))


def _is_program(text: str) -> bool:
    return text.startswith(PROGRAMS) and not text.startswith("maglev-hil:")


def _block_commands(line: str) -> list[tuple[str, str]]:
    """(command, comment) of one line of an sh block: the parts after a `pip install`."""
    code, _, comment = line.partition(" #")
    parts = [p.strip() for p in code.split("&&")]
    return [(p, comment.strip()) for p in parts
            if not p.startswith("pip install") and _is_program(p)]


def _span_is_command(text: str) -> bool:
    return _is_program(text) and not PLACEHOLDER.search(text) and not NAME_ONLY.match(text)


def extract(path: Path) -> list[Command]:
    """The commands of one Markdown file, in document order."""
    doc = path.relative_to(ROOT).as_posix()
    lines = path.read_text().splitlines()
    found: list[tuple[int, str, str]] = []
    prose: list[str] = []  # the lines outside fenced blocks ("" for a block's lines)
    fence: str | None = None
    for n, line in enumerate(lines, 1):
        stripped = line.strip()
        if stripped.startswith("```"):
            fence = stripped[3:].strip() if fence is None else None
            prose.append("")
            continue
        if fence is None:
            prose.append(line)
        else:
            prose.append("")
            if fence == "sh":
                found += [(n, c, k) for c, k in _block_commands(stripped)]
    text = "\n".join(prose)
    for m in re.finditer(r"`([^`]+)`", text):
        span = " ".join(m.group(1).replace("\\|", "|").split())
        if _span_is_command(span):
            found.append((text.count("\n", 0, m.start()) + 1, span, ""))
    return [Command(doc, n, c, k) for n, c, k in sorted(found)]


def documented_commands() -> list[Command]:
    """Every document's commands, README.md first; each text once, where it first appears."""
    seen: set[str] = set()
    out: list[Command] = []
    for path in DOCS:
        for cmd in extract(path):
            if cmd.text not in seen:
                seen.add(cmd.text)
                out.append(cmd)
    return out


COMMANDS = documented_commands()
RUNNABLE = [c for c in COMMANDS if c.text not in CANNOT_RUN]


# -- how long it runs --------------------------------------------------------------------------
def _set(argv: list[str], options: dict[str, str]) -> list[str]:
    """`argv` with each option's value replaced, or the option appended."""
    argv = list(argv)
    for opt, value in options.items():
        if opt in argv:
            argv[argv.index(opt) + 1] = value
        else:
            argv += [opt, value]
    return argv


def _program(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the program's words, its arguments)."""
    n = 3 if argv[:3] == ["python", "-m", "maglev_hil"] else 2 if argv[0] == "python" else 1
    return argv[:n], argv[n:]


def shorten(argv: list[str]) -> list[str]:
    """The same command, short: only the options that set its length change."""
    prog, args = _program(argv)
    if prog[0] == "python" and prog[1].startswith("tools/"):
        assert prog[1] in SHORT_RUN, f"{prog[1]}: add its short-run options to SHORT_RUN"
        return prog + _set(args, SHORT_RUN[prog[1]])
    sub = args[0] if args and not args[0].startswith("-") else None
    if sub is None and "--transport" in args:  # the main job: real time, only shorter
        duration = float(MAIN_DURATION_S)
        if "--inject" in args:  # a drill must reach its frame, and the fault after it
            frame = int(args[args.index("--inject") + 1].split("@")[1])
            duration = max(duration, frame / 1000 + 0.5)
        return prog + _set(args, {"--duration": f"{duration:g}"})
    if sub == "study":
        args = [STUDY_SUBSTITUTE.get(a, a) for a in args]
        return prog + _set(args, STUDY_SHORT)
    if sub == "reproduce":
        return prog + _set(args, REPRODUCE_SHORT)
    return argv


# -- the processes a command needs ---------------------------------------------------------------
@dataclass
class Helper:
    """A process started for the commands (a rig, a Dask scheduler): what it printed first."""

    name: str
    proc: subprocess.Popen
    out: Path
    err: Path
    first_line: str = ""
    returncode: int | None = None
    hung: str = ""  # the process tree when it did not end within 30 s of SIGTERM

    def stop(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()  # the scheduler's signal to end
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.returncode = self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.hung = _process_tree(self.proc.pid)  # what it waited on, for the report
            self.proc.kill()
            self.returncode = self.proc.wait()

    @property
    def stderr(self) -> str:
        return self.err.read_text(errors="replace")


def _process_tree(pid: int) -> str:
    """`ps` lines of pid and its descendants (state, scheduling, CPU, what each waits in)."""
    ps = subprocess.run(["ps", "-eo", "pid,ppid,stat,cls,rtprio,psr,wchan:24,args"],
                        capture_output=True, text=True).stdout.splitlines()
    rows = [ln.split(None, 7) for ln in ps[1:]]
    tree, grew = {str(pid)}, True
    while grew:
        more = {r[0] for r in rows if r[1] in tree} - tree
        grew, tree = bool(more), tree | more
    return "\n".join([ps[0], *(ln for ln, r in zip(ps[1:], rows, strict=True) if r[0] in tree)])


def _start(name: str, line: str, cwd: Path, env: dict[str, str], stdin: int | None = None
           ) -> Helper:
    """`line` in the background (bash exec's it: SIGTERM reaches the program), once it has
    printed its first line."""
    stem = cwd.parent / f"{name}-{time.monotonic_ns()}"
    out, err = stem.with_suffix(".out"), stem.with_suffix(".err")
    with out.open("w") as o, err.open("w") as e:
        proc = subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=cwd, env=env,
                                stdout=o, stderr=e, stdin=stdin)
    helper = Helper(name, proc, out, err)
    deadline = time.monotonic() + 60
    while "\n" not in out.read_text() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    helper.first_line = out.read_text().partition("\n")[0].strip()
    if not helper.first_line:
        helper.stop()
        raise AssertionError(f"{line}: printed nothing (exit {helper.returncode}): "
                             f"{helper.stderr[-2000:]}")
    return helper


SCHEDULER = """\
import sys
from distributed import LocalCluster
with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                  host="127.0.0.1", scheduler_port=0, dashboard_address=None) as cluster:
    print(cluster.scheduler_address, flush=True)
    sys.stdin.read()
"""

#: `--rerun serve` and `--rerun spawn` without a port take 127.0.0.1:9876: one at a time
RERUN_DEFAULT_PORT = threading.Lock()


def _rig_kind(args: list[str]) -> str:
    return "slcan" if "--slcan-pty" in args or "slcan" in args else "serial"


@dataclass
class Outcome:
    """What one command did: the line that ran, its status and output, its helpers."""

    ran: str
    returncode: int
    stdout: str
    stderr: str
    seconds: float
    helpers: list[Helper] = field(default_factory=list)


class Document:
    """One document's commands run in order, in their own copy of the checkout."""

    def __init__(self, doc: str, home: Path) -> None:
        self.cwd = home / "checkout"
        _copy_checkout(self.cwd)
        bin_dir = home / "bin"
        bin_dir.mkdir()
        for name, run in (("maglev-hil", '"$PY" -m maglev_hil'), ("python", '"$PY"')):
            (bin_dir / name).write_text(f'#!/bin/sh\nexec {run} "$@"\n')
            (bin_dir / name).chmod(0o755)
        self.env = {k: v for k, v in os.environ.items()
                    if k not in ("DISPLAY", "WAYLAND_DISPLAY")}  # as on CI: no display
        self.env.update(PY=sys.executable, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
                        PYTHONPATH=str(self.cwd))
        self.rigs: dict[str, Helper] = {}  # the rig of each kind the document started
        # every emulated rig's disc rests on its support (too heavy to lift): the host's
        # command runs as written against it, and a stall of this shared machine cannot
        # throw the disc and decide the test (a levitating disc over a wire is
        # tools/bench_link.py's figure)
        plant = yaml.safe_load(DEFAULT_PLANT.read_text())
        plant["model"]["m_kg"] = 1000.0
        (home / "resting.yaml").write_text(yaml.safe_dump(plant))
        self.resting = ["--plant", str(home / "resting.yaml")]
        self.outcomes: dict[str, Outcome] = {}
        try:
            for cmd in RUNNABLE:
                if cmd.part == doc:
                    try:
                        self.outcomes[cmd.text] = self.run(cmd)
                    except (AssertionError, subprocess.TimeoutExpired) as exc:
                        self.outcomes[cmd.text] = Outcome(cmd.text, -1, "", str(exc), 0.0)
        finally:
            for rig in self.rigs.values():
                rig.stop()

    def run(self, cmd: Command) -> Outcome:
        argv = shorten(shlex.split(cmd.text))
        _, args = _program(argv)
        if args[:1] == ["rig"]:  # a rig for the commands after it: runs until SIGTERM
            t0 = time.monotonic()
            kind = _rig_kind(args)
            if kind in self.rigs:
                self.rigs[kind].stop()
            rig = self.rigs[kind] = _start("rig", _line([*argv, *self.resting]), self.cwd,
                                           self.env)
            return Outcome(_line(argv), 0, rig.first_line, "", time.monotonic() - t0, [rig])
        injects = [a for a in args if "@" in a and args[args.index(a) - 1] == "--inject"]
        if ("--transport" in args and args[args.index("--transport") + 1] == "virtual"
                and "--free-run" not in args
                and all(a.startswith("host-stall@") for a in injects)):
            # real time on the virtual rig: its disc rests, as the emulated rigs' do, so a
            # stall of this machine cannot throw it; so does the watchdog drill's (the rig's
            # watchdog trips at the stalled write whatever the disc does). The sensor drills
            # keep the levitating disc: their faults need it to move
            argv = _set(argv, {"--rig-plant": self.resting[1]})
        default_port = any(a in ("serve", "spawn") for a in args)  # --rerun MODE, no port
        with (RERUN_DEFAULT_PORT if default_port else contextlib.nullcontext(),
              self.with_what_it_needs(argv) as (ready, helpers)):
            line = _line(ready)
            t0 = time.monotonic()
            proc = subprocess.run(["bash", "-c", line], cwd=self.cwd, env=self.env,
                                  capture_output=True, text=True, timeout=300)
            seconds = time.monotonic() - t0
        return Outcome(line, proc.returncode, proc.stdout, proc.stderr, seconds, helpers)

    @contextlib.contextmanager
    def with_what_it_needs(self, argv: list[str]) -> Iterator[tuple[list[str], list[Helper]]]:
        """`argv` on this machine: a physical rig's device becomes an emulated rig's pty,
        `/dev/pts/N` the pty of the rig the document started, a scheduler's address one
        started here (on a free port of 127.0.0.1: Dask's default 8786 may be another
        user's on a shared machine). The helpers are stopped after the command."""
        helpers: list[Helper] = []
        try:
            if any(a.startswith("/dev/ttyUSB") for a in argv):
                rig = _start("rig", _line(["maglev-hil", "rig", "--pty", *self.resting]),
                             self.cwd, self.env)
                helpers.append(rig)
                argv = [rig.first_line if a.startswith("/dev/ttyUSB") else a for a in argv]
                argv = _set(argv, {k: v for k, v in EMULATED_RIG_HOST.items()
                                   if k not in argv})
            if "/dev/pts/N" in argv:
                kind = _rig_kind(argv)
                assert kind in self.rigs, f"no {kind} rig started before {shlex.join(argv)}"
                argv = [self.rigs[kind].first_line if a == "/dev/pts/N" else a for a in argv]
            if "--scheduler" in argv:
                sched = _start("scheduler", shlex.join(["python", "-c", SCHEDULER]),
                               self.cwd, self.env, stdin=subprocess.PIPE)
                helpers.append(sched)
                argv = _set(argv, {"--scheduler": sched.first_line})
            yield argv, helpers
        finally:
            for h in helpers:
                h.stop()


def _line(argv: list[str]) -> str:
    """The words as a shell line; globs (`run*.rrd`) left for the shell."""
    return " ".join(a if re.fullmatch(r"[\w@%+=:,./*~-]+", a) else shlex.quote(a)
                    for a in argv)


def _copy_checkout(dest: Path) -> None:
    """The files git tracks, as they are in this work tree (a user's fresh clone)."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                           check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src, dst = ROOT / name, dest / name
        if not src.is_symlink() and not src.exists():
            continue  # deleted in the work tree
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            dst.symlink_to(os.readlink(src))
        else:
            shutil.copy2(src, dst)


#: Three threads, each running its parts in order, one command at a time: README's tools,
#: README's other commands with commissioning's, and the other documents (about a third of
#: the commands' time each; in two threads, README.md alone set the length)
_HEAVY = ("README.md tools", ("README.md", "docs/commissioning.md"))
STREAMS = (_HEAVY[:1], _HEAVY[1],
           tuple(sorted({c.part for c in RUNNABLE} - {_HEAVY[0], *_HEAVY[1]})))


@pytest.fixture(scope="module")
def run_document(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
                 ) -> Iterator[Callable[[str], Document]]:
    """The documents of the selected tests, run once, the streams side by side."""
    selected = [item.callspec.params.get("cmd") for item in request.session.items
                if isinstance(item, pytest.Function) and hasattr(item, "callspec")]
    wanted = {cmd.part for cmd in selected if isinstance(cmd, Command)}
    homes = {part: tmp_path_factory.mktemp(Path(part).stem.replace(" ", "-"))
             for part in sorted(wanted)}

    def stream(docs: tuple[str, ...]) -> dict[str, Document]:
        return {doc: Document(doc, homes[doc]) for doc in docs if doc in wanted}

    with concurrent.futures.ThreadPoolExecutor(len(STREAMS)) as pool:
        futures = {doc: f for docs in STREAMS for f in [pool.submit(stream, docs)]
                   for doc in docs}
        yield lambda doc: futures[doc].result()[doc]


# -- the tests ------------------------------------------------------------------------------------
def test_the_documents_show_commands():
    """The extraction finds the commands it must: a set-up line after its install, a span
    wrapped over lines; and every document with an sh block of commands yields some."""
    texts = {c.text for c in COMMANDS}
    assert "maglev-hil --transport virtual" in texts
    assert "python -m pytest -q" not in texts  # the suite: CI's, not a documented command
    assert any(t.startswith("maglev-hil --transport virtual --plant configs/plant/paper_delayed"
                            ) and t.endswith("--json") for t in texts)
    for path in DOCS:
        if re.search(r"```sh\n(maglev-hil|python tools/)", path.read_text()):
            assert extract(path), path


def test_cannot_run_holds_only_kernel_can():
    """CANNOT_RUN cannot grow into a skip list: each entry is a documented command that needs
    a kernel CAN interface (not the slcan adapter the emulated rig provides)."""
    texts = {c.text for c in COMMANDS}
    for text in CANNOT_RUN:
        assert text in texts, f"{text!r} is no longer documented: drop it from CANNOT_RUN"
        args = shlex.split(text)
        assert args[args.index("--transport") + 1] == "can" and "slcan" not in args, text


@pytest.mark.parametrize("cmd", RUNNABLE, ids=str)
def test_documented_command_runs(cmd: Command, run_document: Callable[[str], Document]):
    out = run_document(cmd.part).outcomes[cmd.text]
    where = (f"ran ({out.seconds:.1f} s): {out.ran}\nstdout: {out.stdout[-1500:]}\n"
             f"stderr: {out.stderr[-3000:]}")
    assert "Traceback" not in out.stderr, where
    for h in out.helpers:
        assert "Traceback" not in h.stderr, f"{h.name}: {h.stderr[-3000:]}"
        if h.name == "rig":  # stopped after the commands it served: SIGTERM is exit 0
            assert h.returncode == 0, f"rig exit {h.returncode}: {h.stderr[-3000:]}\n{h.hung}"
    assert out.returncode in cmd.expected, where
    args = shlex.split(out.ran)
    if out.returncode == 3:  # a drill: one line naming the fault, as the comment says
        faults = [ln for ln in out.stderr.splitlines() if "error: safety fault" in ln]
        assert len(faults) == 1 and not DISC_OUT.search(faults[0]), where  # the drill's own
        if "watchdog" in cmd.comment:
            assert "watchdog" in faults[0], where
        if m := re.search(r"at frame ~(\d+)", cmd.comment):  # cycles run: skips make fewer
            frame = int(m.group(1))
            at = re.search(r"at cycle (\d+)", faults[0])
            assert at and 0.8 * frame <= int(at.group(1)) <= 1.2 * frame, where
    if out.returncode != 0 and cmd.text in OTHER_STATUS:
        assert "error:" not in out.stderr, where  # a verdict, not a failure to run
    if "--json" in args and args[0] == "maglev-hil" and out.returncode == 0:
        assert isinstance(json.loads(out.stdout), dict), where  # one JSON object on stdout
    if "--rerun" in args:
        mode = args[args.index("--rerun") + 1]
        if mode == "spawn":  # no display here: one warning line, the run goes on
            warnings_ = [ln for ln in out.stderr.splitlines() if "warning: telemetry" in ln]
            assert len(warnings_) == 1 and "spawn" in warnings_[0], where
        if mode == "serve":  # loopback only
            assert "serving on 127.0.0.1:" in out.stderr, where
