#!/usr/bin/env python3
"""Check the live viewer in a real browser: headless Chromium opens Rerun's web viewer on a
live run, and this measures how far behind the run the viewer is, and saves screenshots.

For each mode (--mode, default both):

* ``web``: the main job with ``--rerun web=PORT`` (it serves the page and its data); the page
  is opened as soon as the run prints its URL, before its loop starts;
* ``hub``: ``maglev-hil hub`` first, the page opened on it, then the main job with
  ``--rerun connect=RELAY_PORT``.

The run is the virtual rig in real time at the controller's 1 kHz for --duration s of
cycles (default 60: 60,000 cycles), ended by a fault injected at its last cycle
(``sensor-nan``, exit 3) so that the viewer has a fault to mark; the run is given 10 % more
time (at least 2 s), so that a loaded machine, which skips slots, still reaches that cycle.
``--no-fault`` runs --duration s and ends without one. Extra options after ``--`` go to the
main job. Chromium is Debian's (``chromium``, ``chromium-driver``, driven by selenium), headless,
rendering with SwiftShader (no GPU), loopback only.

What the viewer holds is read from the viewer itself: the web viewer's JS handle
(``window._handle``, set by the page once the Wasm app has started) answers
``viewer_state()``, the Viewer Control API's GetStateResponse (protobuf), which lists each
recording's timelines with the range of times it holds. The newest ``rig_time`` the viewer
has, against the run's own last rig time (the fault's, from the run's --json summary) at the
moment the loop ended (the process's exit minus its telemetry close time), is the lag.
``catch_up_s`` is how long after the loop's end the viewer took to hold the last row.

    python tools/check_viewer.py                         # both modes, 60 s runs
    python tools/check_viewer.py --mode hub --duration 20 --out shots/
    python tools/check_viewer.py --busy 1 --writers 1    # beside a loaded machine

Screenshots (``MODE-live.png`` mid-run, ``MODE-end.png`` once caught up) and ``result.json``
go to --out. Exit status: 0 when in every mode the viewer drew the run and was at most
--max-lag-s behind (default 1 s), 1 when not, 2 for a bad option or a missing browser.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from background_load import BackgroundLoad  # noqa: E402
from tool_args import SHARED_SAFETY, OneLineParser, add_load_arguments, positive  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PY = [sys.executable, "-m", "maglev_hil"]
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
#: the run's timing for a shared machine (tools/tool_args.py): a stall costs frames, not the run
SHARED = ["--rig-watchdog-ms", "250", "--safety", str(SHARED_SAFETY)]
#: headless, no GPU (SwiftShader's WebGL), root (no sandbox), and no name resolved: nothing
#: but 127.0.0.1 is ever asked for (the page's welcome screen would fetch its examples)
CHROME_ARGS = ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
               "--window-size=1600,1000", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader",
               "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
               "--no-first-run", "--disable-extensions", "--disable-background-networking"]
COMMAND_TIMEOUT_S = 60
URL_LINE = re.compile(r"the web viewer: (http://\S+)")
#: the page's state as base64 (a Uint8Array does not cross selenium whole)
STATE_JS = """const h = window._handle; if (!h) return 'none';
if (h.has_panicked()) return 'panic:' + h.panic_message();
const b = h.viewer_state(); let s = '';
for (let i = 0; i < b.length; i += 8192) s += String.fromCharCode(...b.subarray(i, i + 8192));
return btoa(s);"""


# -- the viewer's state: protobuf wire format, read without its schema --------------------------
def _varint(b: bytes, i: int) -> tuple[int, int]:
    x = shift = 0
    while True:
        c = b[i]
        i += 1
        x |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return x, i


def pb_fields(b: bytes) -> Iterator[tuple[int, int | bytes]]:
    """(field number, value) of a protobuf message: a varint, or the bytes of a
    length-delimited field (a nested message or a string). Fixed-width fields are skipped."""
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        kind = key & 7
        if kind == 0:
            v, i = _varint(b, i)
            yield key >> 3, v
        elif kind == 2:
            n, i = _varint(b, i)
            yield key >> 3, b[i:i + n]
            i += n
        elif kind in (1, 5):
            i += 8 if kind == 1 else 4
        else:
            raise ValueError(f"protobuf wire type {kind} at byte {i}")


def _sub(b: bytes, number: int) -> list[bytes]:
    return [v for f, v in pb_fields(b) if f == number and isinstance(v, bytes)]


def _int(b: bytes, number: int) -> int:
    """A varint field; 0 when absent (protobuf leaves defaults out)."""
    return next((v for f, v in pb_fields(b) if f == number and isinstance(v, int)), 0)


@dataclass
class ViewerState:
    """What the page shows: each recording's newest rig time (ns), the views' names."""

    rig_end_ns: list[int]
    views: list[str]


def viewer_state(raw: bytes) -> ViewerState:
    """GetStateResponse (rerun 0.47's viewer_control.proto, as `rerun.Viewer.get_state`
    reads it): recordings = 3 {timelines = 2 {timeline = 1 {name = 1}, time_range = 3
    {start = 1, end = 2}}}, views = 5 {name = 3}."""
    ends = []
    for rec in _sub(raw, 3):
        for tl in _sub(rec, 2):
            names = [n for t in _sub(tl, 1) for n in _sub(t, 1)]
            if names == [b"rig_time"]:
                ranges = _sub(tl, 3)
                ends.append(_int(ranges[0], 2) if ranges else 0)
    views = [n.decode("utf-8", "replace") for v in _sub(raw, 5) for n in _sub(v, 3)]
    return ViewerState(ends, views)


# -- processes -----------------------------------------------------------------------------------
def free_ports(n: int) -> int:
    """A port P with P .. P+n-1 free on 127.0.0.1 now."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p + n > 65535:
            continue
        try:
            with contextlib.ExitStack() as stack:
                for k in range(n):
                    t = stack.enter_context(socket.socket())
                    t.bind(("127.0.0.1", p + k))
            return p
        except OSError:
            continue
    raise RuntimeError("no free ports on 127.0.0.1")


class Proc:
    """A child whose stderr lines are read on a thread (kept, and searchable while it runs)."""

    def __init__(self, argv: list[str], stdout: bool = False) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
        self.p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  stdout=subprocess.PIPE if stdout else subprocess.DEVNULL,
                                  text=True, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        self.err: list[str] = []
        self.out = ""
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self._o = threading.Thread(target=self._read_out, daemon=True) if stdout else None
        if self._o:
            self._o.start()
        self.exited_at: float | None = None

    def _read(self) -> None:
        assert self.p.stderr is not None
        for line in self.p.stderr:
            self.err.append(line)
            self.lines.put(line)

    def _read_out(self) -> None:
        assert self.p.stdout is not None
        self.out = self.p.stdout.read()

    def wait_line(self, pattern: re.Pattern[str], timeout_s: float) -> re.Match[str]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                m = pattern.search(self.lines.get(timeout=0.1))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            if m:
                return m
        raise RuntimeError(f"no line matching {pattern.pattern!r} within {timeout_s:g} s; "
                           f"stderr: {''.join(self.err)[-600:]}")

    def poll(self) -> int | None:
        rc = self.p.poll()
        if rc is not None and self.exited_at is None:
            self.exited_at = time.monotonic()
        return rc

    def finish(self, timeout_s: float = 60) -> int:
        rc = self.p.wait(timeout_s)
        self.poll()
        self._t.join(5)
        if self._o:
            self._o.join(5)
        return rc

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


def browser(chromium: str, chromedriver: str) -> Any:
    """Headless Chromium under chromedriver (selenium)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    opts.page_load_strategy = "none"  # get() returns at once; the Wasm app is waited for
    for a in CHROME_ARGS:
        opts.add_argument(a)
    drv = webdriver.Chrome(options=opts, service=Service(chromedriver))
    drv.set_page_load_timeout(120)
    # a renderer that never draws again would hold a screenshot forever: every request to
    # the driver gets at most this long
    drv.command_executor._client_config.timeout = COMMAND_TIMEOUT_S
    return drv


# -- one check -------------------------------------------------------------------------------------
@dataclass
class Result:
    mode: str
    url: str = ""
    exit_status: int | None = None
    run_end_s: float | None = None  # the run's last rig time
    viewer_at_loop_end_s: float | None = None  # the newest rig time the viewer had then
    lag_s: float | None = None
    max_lag_during_run_s: float | None = None  # estimated: rig time = wall time since start
    catch_up_s: float | None = None  # after the loop's end, until the viewer has the last row
    app_started_s: float | None = None  # page load until the Wasm app ran
    views: list[str] = field(default_factory=list)
    dropped_blocks: int | None = None
    screenshots: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    samples: list[tuple[float, float]] = field(default_factory=list)  # (wall s, viewer rig s)

    @property
    def ok(self) -> bool:
        return not self.problems


RATE_HZ = 1000.0


def run_argv(args: argparse.Namespace, rerun: str) -> list[str]:
    """The main job: --duration s of cycles, then the fault (its frame counts cycles run);
    the run's own --duration has slack for the slots a loaded machine skips."""
    if not args.fault:
        return [*PY, "--transport", "virtual", "--duration", f"{args.duration:g}", *SHARED,
                "--rerun", rerun, "--json", *args.extra]
    frame = max(1, round(args.duration * RATE_HZ) - 1)  # the last of --duration s of cycles
    length = args.duration + max(2.0, 0.1 * args.duration)
    return [*PY, "--transport", "virtual", "--duration", f"{length:g}", *SHARED,
            "--inject", f"sensor-nan@{frame}", "--rerun", rerun, "--json", *args.extra]


def run_end_s(summary: dict[str, Any]) -> float:
    """The run's last rig time: its fault's, else its length."""
    faults = (summary.get("safety") or {}).get("faults")
    fault = faults[0] if isinstance(faults, list) and faults else faults
    if isinstance(fault, dict) and fault.get("t_s") is not None:
        return float(fault["t_s"])
    return float(summary["run"]["duration_s"])


def check(mode: str, args: argparse.Namespace, drv: Any, out: Path) -> Result:
    res = Result(mode)
    hub: Proc | None = None
    run: Proc | None = None
    try:
        if mode == "hub":
            port = free_ports(2)
            hub = Proc([*PY, "hub", "--port", str(port), "--relay-port", str(port + 1)])
            res.url = hub.wait_line(URL_LINE, 60)[1]
            t_load = time.monotonic()
            drv.get(res.url)
            _wait_app(drv, res, t_load)
            run = Proc(run_argv(args, f"connect={port + 1}"), stdout=True)
        else:
            port = free_ports(2)
            run = Proc(run_argv(args, f"web={port}"), stdout=True)
            res.url = run.wait_line(URL_LINE, 60)[1]
            drv.get(res.url)  # before the loop's first row: the page waits for data
            t_load = time.monotonic()
        _follow(drv, run, res, args, out, t_load)
        if hub is not None and hub.poll() is not None:
            res.problems.append(f"the hub exited ({hub.poll()}) during the run")
    except Exception as exc:  # noqa: BLE001 - the check's own failure, reported as one
        res.problems.append(f"{type(exc).__name__}: {exc}")
    finally:
        for proc in (run, hub):
            if proc is not None:
                proc.stop()
    return res


def _wait_app(drv: Any, res: Result, t_load: float, timeout_s: float = 120) -> None:
    from selenium.common.exceptions import TimeoutException

    end = time.monotonic() + timeout_s
    started = False
    while time.monotonic() < end:
        with contextlib.suppress(TimeoutException):
            started = drv.execute_script("return window._handle != null")
        if started:
            res.app_started_s = round(time.monotonic() - t_load, 2)
            return
        time.sleep(0.1)
    raise RuntimeError(f"the web viewer's Wasm app did not start within {timeout_s:g} s")


def _state(drv: Any) -> ViewerState | str | None:
    """The page's state; None while its renderer is too busy to answer (a sample missed),
    a string when it has no viewer (or the viewer panicked)."""
    from selenium.common.exceptions import TimeoutException

    try:
        r = drv.execute_script(STATE_JS)
    except TimeoutException:
        return None
    if r == "none":  # the Wasm app has not started (yet)
        return None
    if r.startswith("panic:"):
        return r
    return viewer_state(base64.b64decode(r))


def _follow(drv: Any, run: Proc, res: Result, args: argparse.Namespace, out: Path,
            t_load: float) -> None:
    """Sample the viewer every --every-s until the run has ended and the viewer holds its
    last row (or --after-s passed); screenshots mid-run and at the end."""
    t0 = time.monotonic()
    shot_mid = False
    last: ViewerState | None = None
    summary: dict[str, Any] | None = None
    end_s: float | None = None
    loop_end = 0.0  # the loop's end, s after t0 (known once the run has exited)
    while True:
        st = _state(drv)
        now = time.monotonic()
        if st is None:
            if run.poll() is not None and now - (run.exited_at or now) > args.after_s:
                res.problems.append("the page had not answered (its Wasm app not started, "
                                    f"or too busy) {args.after_s:g} s after the run")
                break
            time.sleep(args.every_s)
            continue
        if res.app_started_s is None:
            res.app_started_s = round(now - t_load, 2)
        if isinstance(st, str):
            res.problems.append(f"the viewer: {st}")
            break
        last = st
        newest = max(st.rig_end_ns, default=0) * 1e-9
        res.samples.append((round(now - t0, 3), round(newest, 4)))
        if not shot_mid and newest >= args.duration / 2:
            res.screenshots.append(_shot(drv, out / f"{res.mode}-live.png", tries=1))
            shot_mid = True
        if run.poll() is not None and summary is None:
            run.finish()
            res.exit_status = run.p.returncode
            try:
                summary = json.loads(run.out)
            except ValueError:
                res.problems.append(f"the run printed no summary (exit {res.exit_status}): "
                                    f"{''.join(run.err)[-400:]}")
                break
            end_s = run_end_s(summary)
            res.run_end_s = round(end_s, 6)
            if args.fault and res.exit_status != 3:
                res.problems.append(f"the injected fault did not end the run (exit "
                                    f"{res.exit_status}): no fault for the viewer to mark")
            tel = summary.get("telemetry") or {}
            res.dropped_blocks = tel.get("dropped_blocks")
            loop_end = (run.exited_at or now) - float(tel.get("close_s") or 0.0) - t0
            res.viewer_at_loop_end_s = _at(res.samples, loop_end)
            res.lag_s = round(end_s - res.viewer_at_loop_end_s, 3) + 0.0  # no -0.0
            start = loop_end - end_s  # rig time 0, in this loop's wall clock (real time)
            during = [(w - start) - v for w, v in res.samples if start + 1.0 <= w <= loop_end]
            res.max_lag_during_run_s = round(max(during), 3) if during else None
        if end_s is not None:
            if newest >= end_s - 0.002:
                res.catch_up_s = round(max(0.0, now - t0 - loop_end), 2)
                break
            if now - t0 - loop_end > args.after_s:
                break
        time.sleep(args.every_s)
    time.sleep(1.0)  # a frame or two drawn with the last rows
    res.screenshots.append(_shot(drv, out / f"{res.mode}-end.png"))
    if last is not None:
        res.views = last.views
        if not any(last.rig_end_ns):
            res.problems.append("the viewer never showed a row of the run")
    if res.lag_s is not None and res.lag_s > args.max_lag_s:
        res.problems.append(f"the viewer was {res.lag_s:.3f} s behind at the run's end "
                            f"(at most {args.max_lag_s:g} s)")


def _at(samples: list[tuple[float, float]], wall: float) -> float:
    """The viewer's newest rig time at `wall`, from the samples (the last one before it)."""
    before = [v for w, v in samples if w <= wall]
    return before[-1] if before else 0.0


def _shot(drv: Any, path: Path, tries: int = 3) -> str:
    """A screenshot ("" if none could be had); a renderer too busy to answer (chromedriver's
    10 s, or COMMAND_TIMEOUT_S) is asked again."""
    for _ in range(tries):
        try:
            drv.save_screenshot(str(path))
            return str(path)
        except Exception:  # noqa: BLE001 - selenium's timeout, or urllib3's
            continue
    return ""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = OneLineParser(prog="check_viewer", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=("web", "hub", "both"), default="both",
                   help="--rerun web, --rerun connect to a hub, or both (default)")
    p.add_argument("--duration", type=positive, default=60.0,
                   help="the run's length in cycles, as seconds at 1 kHz (default 60)")
    p.add_argument("--fault", action=argparse.BooleanOptionalAction, default=True,
                   help="end the run with sensor-nan injected at its last cycle (default); "
                        "--no-fault: no fault")
    p.add_argument("--max-lag-s", type=positive, default=1.0,
                   help="the most the viewer may be behind at the run's end, s (default 1)")
    p.add_argument("--after-s", type=positive, default=30.0,
                   help="how long to wait after the run for the viewer to catch up")
    p.add_argument("--every-s", type=positive, default=0.25, help="sampling interval")
    p.add_argument("--out", type=Path, default=None, help="screenshots and result.json")
    p.add_argument("--chromium", default=CHROMIUM, help=f"the browser (default {CHROMIUM})")
    p.add_argument("--chromedriver", default=CHROMEDRIVER,
                   help=f"its driver (default {CHROMEDRIVER})")
    add_load_arguments(p, "the checks")
    p.add_argument("--json", action="store_true", help="print result.json on stdout")
    args = p.parse_args(argv)
    args.extra = extra
    if args.duration * RATE_HZ < 2:
        p.error("--duration must cover at least 2 cycles (0.002 s)")
    for exe in (args.chromium, args.chromedriver):
        if shutil.which(exe) is None:
            print(f"check_viewer: error: {exe} not found (tools/setup_test_packages.sh "
                  "installs Debian's chromium and chromium-driver)", file=sys.stderr)
            return 2
    try:
        import selenium  # noqa: F401
    except ImportError:
        print("check_viewer: error: selenium is not installed (pip install -e '.[test]')",
              file=sys.stderr)
        return 2
    # SIGTERM unwinds like Ctrl-C: the browser, the hub and the run are stopped (finally)
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(1))
    out = args.out or Path(tempfile.mkdtemp(prefix="check_viewer."))
    out.mkdir(parents=True, exist_ok=True)
    modes = ["web", "hub"] if args.mode == "both" else [args.mode]
    results = []
    with BackgroundLoad(busy=args.busy, writers=args.writers) as beside:
        for mode in modes:
            drv = browser(args.chromium, args.chromedriver)
            try:
                results.append(check(mode, args, drv, out))
            finally:
                drv.quit()
    doc = {"duration_s": args.duration, "max_lag_s": args.max_lag_s,
           "beside": beside.describe(), "results": [asdict(r) for r in results]}
    (out / "result.json").write_text(json.dumps(doc, indent=1))
    for r in results:
        verdict = "ok" if r.ok else "FAILED: " + "; ".join(r.problems)
        print(f"check_viewer: {r.mode}: run ended at rig time {r.run_end_s} s (exit "
              f"{r.exit_status}); the viewer had {r.viewer_at_loop_end_s} s then: {r.lag_s} s "
              f"behind (during the run at most {r.max_lag_during_run_s} s), all of it "
              f"{r.catch_up_s} s later; {len(r.views)} views; {verdict}", file=sys.stderr)
    print(f"check_viewer: beside it: {doc['beside']}; screenshots and result.json in {out}",
          file=sys.stderr)
    if args.json:
        print(json.dumps(doc))
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
