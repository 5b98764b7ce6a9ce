"""Nothing the project starts listens beyond loopback unless the user names an address: each
server-ish command runs with a tiny workload while its process tree's listening sockets are
sampled (tests/net_helpers.py), and every one must be on 127.0.0.1 or ::1. Dask's HTTP
servers (distributed starts them even without a dashboard) serve nothing unless
`--dashboard` asks; `--rerun spawn` uses only a viewer maglev-hil started."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import psutil
import pytest
from net_helpers import beyond_loopback, watch

from maglev_hil import exitcodes

PY = [sys.executable, "-m", "maglev_hil"]
#: a real-time run that a stall of the shared machine cannot end early: the virtual rig's
#: watchdog observes, the host's sensor timeout is the shared machine's (200 ms, inside a
#: 250 ms rig watchdog; the default 5 ms tripped on a 15 ms stall at load 9), and the
#: tests give the resting disc (`--rig-plant`, conftest)
REALTIME = ["--transport", "virtual", "--no-rt", "--rig-watchdog-ms", "250", "--safety",
            "shared-machine"]
STUDY = """\
name: tiny
plant: paper
controllers: [ppi]
duration_s: 0.4
seeds: 2
sweeps:
  - {param: l_scale, values: [0.8, 1.25]}
family: {rigs: 2, seed: 5}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(args: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([*PY, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, **(env or {})})


def finish(proc: subprocess.Popen) -> tuple[str, str]:
    out, err = proc.communicate(timeout=120)
    return out, err


@pytest.fixture
def study_file(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(STUDY)
    return p


@pytest.mark.parametrize("workers", [0, 2])
def test_study_listens_on_loopback_only(tmp_path, study_file, workers):
    proc = start(["study", str(study_file), "--out", str(tmp_path / "out"), "--no-plots",
                  "--no-progress", "--workers", str(workers)])
    seen = watch(proc)
    out, err = finish(proc)
    assert proc.returncode == exitcodes.OK, err
    # the scheduler's and each worker's comm and HTTP servers: 4 in process, 2 + 2 x 2 with
    # worker processes (each of those in its own process)
    assert len(seen) >= (4 if workers == 0 else 6), seen
    assert beyond_loopback(seen) == [], seen
    assert 8787 not in {port for _, _, port in seen}, seen  # Dask's fixed dashboard port
    if workers:
        assert len({pid for pid, _, _ in seen}) == 1 + workers, seen
    assert "Traceback" not in err


def test_the_local_clusters_http_servers_serve_nothing_without_a_dashboard():
    """distributed starts an HTTP server on the scheduler and on each worker whatever it is
    told; ours serve no route (no /metrics, /info, /eventstream, /proxy ...)."""
    from dask.distributed import Client

    from maglev_hil.study import local_cluster

    with local_cluster(0) as cluster, Client(cluster) as client:
        assert client.submit(sum, [1, 2]).result() == 3
        servers = [cluster.scheduler.http_server,
                   *(w.http_server for w in cluster.workers.values())]
        for server in servers:
            assert server.address == "127.0.0.1"
            for path in ("/metrics", "/info/main/workers.html", "/health", "/status",
                         "/eventstream", "/proxy/8787/127.0.0.1/status"):
                with pytest.raises(urllib.error.HTTPError) as e:
                    urllib.request.urlopen(f"http://127.0.0.1:{server.port}{path}", timeout=10)
                assert e.value.code == 404, path


def test_a_dashboard_asked_for_is_served_where_asked(tmp_path, study_file):
    port = free_port()
    p = subprocess.run([*PY, "study", str(study_file), "--out", str(tmp_path / "o"),
                        "--no-plots", "--no-progress", "--dashboard", str(port)],
                       capture_output=True, text=True, timeout=240)
    assert p.returncode == exitcodes.OK, p.stderr
    assert f"study: the Dask dashboard: http://127.0.0.1:{port}/status" in p.stderr
    assert "warning" not in p.stderr  # study has no pre-flight check: no other warning


def test_a_dashboard_beyond_loopback_is_one_warning_line(tmp_path, study_file):
    p = subprocess.run([*PY, "study", str(study_file), "--out", str(tmp_path / "o"),
                        "--no-plots", "--no-progress", "--dashboard", f"0.0.0.0:{free_port()}"],
                       capture_output=True, text=True, timeout=240)
    assert p.returncode == exitcodes.OK, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and "beyond loopback" in warnings[0], p.stderr


def test_tune_listens_on_nothing_beyond_loopback(tmp_path):
    proc = start(["tune", "--controller-type", "ppi", "--out", str(tmp_path / "t.yaml"),
                  "--evaluations", "4", "--popsize", "2", "--rigs", "1", "--duration", "0.3",
                  "--quiet"])
    seen = watch(proc)
    out, err = finish(proc)
    assert proc.returncode == exitcodes.OK, err
    assert beyond_loopback(seen) == [], seen  # tune runs in this process: no server at all
    assert seen == set(), seen


def test_rerun_serve_listens_on_loopback_by_default(resting_rig_plant):
    port = free_port()
    proc = start([*REALTIME, "--duration", "3", "--rig-plant", str(resting_rig_plant),
                  "--rerun", f"serve={port}", "--json"])
    seen = watch(proc)
    out, err = finish(proc)
    assert proc.returncode == exitcodes.OK, err
    assert {(ip, p) for _, ip, p in seen} == {("127.0.0.1", port)}, seen
    assert "beyond loopback" not in err, err
    assert json.loads(out)["telemetry"]["outputs"][0]["status"] == "ok"


def test_rerun_serve_beyond_loopback_warns_in_one_line():
    port = free_port()
    p = subprocess.run([*PY, "--transport", "virtual", "--free-run", "--duration", "1",
                        "--rerun", f"serve=0.0.0.0:{port}", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == exitcodes.OK, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if "beyond loopback" in ln]
    assert len(warnings) == 1, p.stderr
    assert warnings[0].startswith(f"maglev-hil: warning: --rerun serve=0.0.0.0:{port}: ")


@pytest.fixture
def headless_viewer(tmp_path: Path) -> dict[str, str]:
    """$MAGLEV_HIL_VIEWER: the SDK's own viewer binary as a headless gRPC server (no display
    here), and a private $XDG_RUNTIME_DIR for the registry of viewers started."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    script = tmp_path / "viewer.sh"
    script.write_text(f'#!/bin/sh\nexec "{exe}" --serve-relay "$@"\n')
    script.chmod(0o755)
    run_dir = tmp_path / "run"
    run_dir.mkdir(mode=0o700)
    return {"MAGLEV_HIL_VIEWER": str(script), "XDG_RUNTIME_DIR": str(run_dir),
            "RUST_LOG": "off"}


def _kill_viewer(env: dict[str, str], port: int) -> None:
    """End the viewer the run started (it outlives runs), by the pid it was registered with."""
    note = Path(env["XDG_RUNTIME_DIR"]) / "maglev-hil" / "viewers" / f"{port}.json"
    with contextlib.suppress(OSError, ValueError, KeyError, psutil.Error):
        psutil.Process(json.loads(note.read_text())["pid"]).kill()


def test_rerun_spawn_listens_on_loopback_and_reuses_only_its_own_viewer(
        resting_rig_plant, headless_viewer):
    port = free_port()
    args = [*REALTIME, "--duration", "3", "--rig-plant", str(resting_rig_plant), "--rerun",
            f"spawn={port}", "--json"]
    try:
        proc = start(args, headless_viewer)
        seen = watch(proc)
        out, err = finish(proc)
        assert proc.returncode == exitcodes.OK, err
        assert ("127.0.0.1", port) in {(ip, p) for _, ip, p in seen}, (seen, err)
        assert beyond_loopback(seen) == [], seen
        assert json.loads(out)["telemetry"]["outputs"][0]["status"] == "ok", err
        # the viewer outlives the run; a second run on its port streams to it
        again = subprocess.run([*PY, *args], capture_output=True, text=True, timeout=120,
                               env={**os.environ, **headless_viewer})
        assert again.returncode == exitcodes.OK, again.stderr
        o = json.loads(again.stdout)["telemetry"]["outputs"][0]
        assert o["status"] == "ok" and o["dropped_blocks"] == 0, o
    finally:
        _kill_viewer(headless_viewer, port)


def test_rerun_spawn_refuses_a_port_that_something_else_listens_on(headless_viewer):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = subprocess.run([*PY, "--transport", "virtual", "--free-run", "--duration", "1",
                            "--rerun", f"spawn={port}"], capture_output=True, text=True,
                           timeout=120, env={**os.environ, **headless_viewer})
    assert p.returncode == exitcodes.BAD_INPUT, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert f"spawn=127.0.0.1:{port}" in lines[0] and "started by maglev-hil" in lines[0]


def test_rerun_web_serves_its_page_and_relay_on_loopback_only(resting_rig_plant):
    """`--rerun web=PORT`: the page on PORT, its relay on PORT+1, both 127.0.0.1 (rerun-sdk's
    serve_web_viewer is told the address), the URL printed naming that relay."""
    port = free_port()
    while port == 65535:
        port = free_port()
    proc = start([*REALTIME, "--duration", "1", "--rig-plant", str(resting_rig_plant),
                  "--rerun", f"web={port}", "--json"])
    seen = watch(proc)
    out, err = finish(proc)
    assert proc.returncode == exitcodes.OK, err
    assert {(ip, p) for _, ip, p in seen} == {("127.0.0.1", port), ("127.0.0.1", port + 1)}, seen
    url = (f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port + 1}"
           "%2Frelay")
    assert f"maglev-hil: telemetry: the web viewer: {url}\n" in err, err
    o = json.loads(out)["telemetry"]["outputs"][0]
    assert (o["output"], o["url"], o["status"], o["dropped_blocks"]) == ("web", url, "ok", 0), o


def test_the_hub_listens_on_loopback_only_and_ends_on_ctrl_c():
    """`maglev-hil hub`: the web viewer and the relay, 127.0.0.1 only, until SIGINT (exit 0);
    a second hub on a taken port is one line, exit 2."""
    import signal
    import time

    from net_helpers import listening

    port, relay = free_port(), free_port()
    proc = start(["hub", "--port", str(port), "--relay-port", str(relay)])
    try:
        end = time.monotonic() + 60
        seen: set = set()
        while {p for _, _, p in seen} != {port, relay} and time.monotonic() < end:
            assert proc.poll() is None, proc.communicate()
            seen = listening(proc.pid)
            time.sleep(0.05)
        assert {(ip, p) for _, ip, p in seen} == {("127.0.0.1", port), ("127.0.0.1", relay)}
        taken = subprocess.run([*PY, "hub", "--port", str(port), "--relay-port",
                                str(free_port())], capture_output=True, text=True, timeout=60)
        assert taken.returncode == exitcodes.BAD_INPUT, taken.stderr
        assert taken.stderr.splitlines() == [
            f"maglev-hil: error: --port {port}: cannot listen on 127.0.0.1:{port}: Address "
            "already in use"], taken.stderr
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = finish(proc)
    assert proc.returncode == exitcodes.OK, err
    assert "Traceback" not in err
    assert listening(proc.pid) == set()
    assert (f"maglev-hil hub: the web viewer: http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F"
            f"%2F127.0.0.1%3A{relay}%2Frelay") in err, err
