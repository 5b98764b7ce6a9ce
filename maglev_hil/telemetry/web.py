"""Rerun's web viewer for `--rerun web` and `maglev-hil hub`: the page's URL, and serving the
page from the logging process (on its telemetry thread, after the relay it reads from is
listening, so a page opened as soon as the URL is printed finds its data source).

The page is the web viewer the SDK embeds (`rr.serve_web_viewer`), bound to 127.0.0.1 only
(rerun-sdk 0.47's default; given explicitly all the same). The URL names the relay in its
`url` query parameter, so the page connects to it whether it is opened before the run's
first row or after its last (the relay keeps the recording for late viewers).
"""

from __future__ import annotations

import sys
import time
from urllib.parse import quote

from maglev_hil.telemetry.options import Output


def page_url(host: str, port: int, relay_url: str) -> str:
    """The address of the web viewer on host:port, reading from the relay at `relay_url`."""
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/?url={quote(relay_url, safe='')}"


def serve_page(output: Output, wait_s: float = 10.0) -> None:
    """Serve the web viewer for `output` (kind web) and print its URL once it answers.
    RuntimeError (the SDK's) if the port cannot be had; TimeoutError if it never answers."""
    from maglev_hil.telemetry.stream import import_rerun
    from maglev_hil.telemetry.viewer import port_open

    rr = import_rerun()
    rr.serve_web_viewer(bind_ip=output.host, web_port=output.port, open_browser=False)
    end = time.monotonic() + wait_s
    while not port_open(output.host, output.port):
        if time.monotonic() > end:
            raise TimeoutError(f"the web viewer did not listen on {output.target} within "
                               f"{wait_s:g} s")
        time.sleep(0.05)
    print(f"maglev-hil: telemetry: the web viewer: {output.url}", file=sys.stderr, flush=True)
