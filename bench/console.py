"""``jimi bench console``: the scope's end-to-end latency and frame rate, and the server's CPU.

Three processes, as on the bench: the emulator (two benches, telemetry at 1 kHz each), the
console (``jimi console --boards ...``) and headless Chromium. The scope page shows 32
channels (16 per board) over a 10 s window: 320,000 points in view.

- ``e2e_latency_ms``: per drawn scope frame, the page records when its draw ended
  (``performance.now()``) and the newest board timestamp it drew (``lastView.t1``, a hook on
  the scope's frame function installed by this benchmark). Board time maps to host time as
  the driver sees it: the emulator's board clock is the host's monotonic clock (as in
  ``jimi bench wire``). Browser time maps to host time by the round trip of
  ``performance.now()`` with the smallest delay (its half is the mapping's uncertainty,
  reported as ``clock_sync_uncertainty_ms``). Only frames that drew new samples count; the
  frame's presentation on screen (up to one display frame later) is not included.
- ``e2e_stages_ms`` splits it (p50, p99 each): ``board_to_console`` (emulator send, UDP,
  driver decode: the console's own ``latency_us`` channel of each frame, one of the 16 per
  board), ``board_to_browser`` (the newest sample of each binary frame until the page
  receives it: adds the console's batching, its send period ``server_frame_period_ms``, and
  the websocket), ``browser_to_drawn`` (that arrival until the end of the draw showing it:
  waiting for the animation frame, and drawing). ``page_stage_ms_per_frame`` is the page's
  own timing of a frame (``window.jimiScope.profile``: receive, trigger, range, grid,
  traces, cursors, readouts); its sum over the drawing stages is ``draw_ms``.
- ``scope_fps``: drawn frames per second of that page (one browser connected).
- ``server_cpu_percent``: CPU time of the console process over wall time, with three
  browser contexts (three sessions, three scope streams, in one Chromium) connected to it.
"""

from __future__ import annotations

import bisect
import json
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Final

from backend.child_process import ChildProcess
from bench.chromium import CHROMIUM, CHROMIUM_ARGS
from bench.wire import START_TIMEOUT_S, cpu_seconds, start_emulator
from console.serve import start_console_process
from drivers.counters import LatencyStats
from drivers.errors import DriverError

CHANNELS_PER_BOARD: Final = 16
#: The scope's 1000 ms/div time base: a 10 s window.
TIMEBASE_MS: Final = "1000"
BROWSERS: Final = 3
#: The console's derived channel of board-to-host latency [us] per frame (console/flows.py).
LATENCY_KEY: Final = "latency_us"

#: Wraps the scope's per-frame function and its stream's frame decoder (once per page):
#: after each draw, (draw end [ms], newest drawn [s]); after each binary frame is appended,
#: (arrival [ms], newest sample held [s]). Each call starts new records.
_HOOK: Final = """() => {
  const s = window.jimiScope;
  window.jimiDrawn = [];
  window.jimiArrived = [];
  if (s.benchHooked) return;
  s.benchHooked = true;
  const draw = s.frame.bind(s);
  s.frame = () => {
    draw();
    if (s.lastView && !s.frozen) window.jimiDrawn.push([performance.now(), s.lastView.t1]);
  };
  const stream = s.stream, binary = stream.binary.bind(stream);
  stream.binary = (buffer) => {
    const at = performance.now();
    binary(buffer);
    window.jimiArrived.push([at, s.newest()]);
  };
}"""
#: The board-to-console latency [us] the console computed for the newest n samples of each
#: latency channel the page holds.
_LATENCIES: Final = """(n) => {
  const s = window.jimiScope, out = [];
  for (const name of s.shownChannels()) {
    if (!name.endsWith('.latency_us')) continue;
    const r = s.rings.get(name);
    for (let i = Math.max(r.first, r.n - n); i < r.n; i++) {
      const v = r.value(i);
      if (v === v) out.push(v);
    }
  }
  return out;
}"""
_POINTS_IN_VIEW: Final = """() => {
  const s = window.jimiScope, v = s.lastView;
  let n = 0;
  for (const name of s.shownChannels()) {
    const r = s.rings.get(name);
    if (r) n += r.lowerBound(v.t1 + 1e-9) - r.lowerBound(v.t0);
  }
  return n;
}"""


def _start_console(endpoints: list[tuple[str, str, int]], workdir: str) -> tuple[ChildProcess, str]:
    """``jimi console`` on the boards, in its own process; returns it and its URL."""
    boards = [(host, port) for _, host, port in endpoints]
    return start_console_process(boards, Path(workdir) / "audit.log", START_TIMEOUT_S)


def wait_http(url: str, timeout_s: float = 30.0) -> None:
    """Return once ``url`` answers (the console prints its URL before it listens);
    ``DriverError`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2.0):
                return
        except (urllib.error.URLError, OSError):
            if time.monotonic() > deadline:
                raise DriverError(f"the console at {url} did not answer") from None
            time.sleep(0.2)


def _channels(base: str, token: str) -> tuple[list[str], float]:
    """The 32 channels the page shows, and the console's binary frame rate [Hz]."""
    with urllib.request.urlopen(f"{base}/api/scope/channels?token={token}", timeout=5.0) as r:
        catalog = json.load(r)
    by_board: dict[str, list[str]] = {}
    for ch in catalog["channels"]:
        by_board.setdefault(ch["board"], []).append(ch["name"])
    # Each board's first fields, and the console's board-to-host latency of every frame (the
    # first stage of the end-to-end latency, read back from the page's rings).
    names = [
        n
        for board in sorted(by_board)
        for n in [*by_board[board][: CHANNELS_PER_BOARD - 1], f"{board}.{LATENCY_KEY}"]
    ]
    if len(names) != 2 * CHANNELS_PER_BOARD:
        raise DriverError(f"expected two boards of {CHANNELS_PER_BOARD}+ channels, got {by_board}")
    return names, float(catalog["frame_hz"])


def _open_scope(browser: Any, base: str, token: str, channels: list[str]) -> Any:
    """A fresh browser context (its own cookie and session) on the scope page, 10 s window."""
    page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
    # The token in the URL leaves the cookie the scope's websocket then presents.
    page.goto(f"{base}/scope?token={token}&channels={','.join(channels)}")
    page.wait_for_function("() => document.querySelector('#link-state')?.textContent === 'live'")
    page.select_option("#timebase", TIMEBASE_MS)
    return page


def _browser_offset_ms(page: Any, tries: int = 15) -> tuple[float, float]:
    """(host monotonic ms - performance.now(), half the best round trip [ms])."""
    best: tuple[float, float] | None = None
    for _ in range(tries):
        h0 = time.monotonic_ns()
        p = float(page.evaluate("performance.now()"))
        h1 = time.monotonic_ns()
        rtt_ms = (h1 - h0) / 1e6
        if best is None or rtt_ms < best[1] * 2:
            best = ((h0 + h1) / 2e6 - p, rtt_ms / 2)
    assert best is not None
    return best


def _quantiles(values: list[float]) -> dict[str, float]:
    stats = LatencyStats.of(values)
    return {"p50": stats.p50, "p99": stats.p99}


def _measure_page(page: Any, seconds: float) -> dict[str, Any]:
    """Latency, its stages, and frame rate of one scope page over ``seconds``."""
    page.evaluate(_HOOK)
    offset0, half0 = _browser_offset_ms(page)
    time.sleep(seconds)
    drawn: list[list[float]] = page.evaluate("window.jimiDrawn")
    arrived: list[list[float]] = page.evaluate("window.jimiArrived")
    board_to_console_us: list[float] = page.evaluate(_LATENCIES, int(seconds * 1000))
    offset1, half1 = _browser_offset_ms(page)
    offset = (offset0 + offset1) / 2
    # Frames that brought new samples: when each newest board time first reached the page.
    arrivals: list[tuple[float, float]] = []
    for at_ms, newest_s in arrived:
        if not arrivals or newest_s > arrivals[-1][0]:
            arrivals.append((newest_s, at_ms))
    newest_times = [t for t, _ in arrivals]
    latencies: list[float] = []
    waits: list[float] = []
    newest = float("-inf")
    for at_ms, t1_s in drawn:
        if t1_s > newest:  # frames that drew new samples
            newest = t1_s
            latencies.append(at_ms + offset - t1_s * 1e3)
            k = bisect.bisect_left(newest_times, t1_s)
            if k < len(arrivals) and arrivals[k][0] == t1_s:
                waits.append(at_ms - arrivals[k][1])
    span_s = (drawn[-1][0] - drawn[0][0]) / 1e3 if len(drawn) > 1 else 0.0
    profile: dict[str, float] = page.evaluate("window.jimiScope.profile.ms")
    return {
        "e2e_latency_ms": _quantiles(latencies),
        "e2e_stages_ms": {
            "board_to_console": _quantiles([us / 1e3 for us in board_to_console_us]),
            "board_to_browser": _quantiles([at + offset - t * 1e3 for t, at in arrivals]),
            "browser_to_drawn": _quantiles(waits),
        },
        "scope_fps": (len(drawn) - 1) / span_s if span_s > 0 else 0.0,
        "frames_drawn": len(drawn),
        "frames_with_new_samples": len(latencies),
        "frames_received": len(arrived),
        "clock_sync_uncertainty_ms": max(half0, half1),
        "points_in_view": int(page.evaluate(_POINTS_IN_VIEW)),
        "draw_ms": float(page.evaluate("window.jimiScope.drawMs")),
        "page_stage_ms_per_frame": profile,
    }


def run_console_bench(
    seconds: float = 5.0, fill_s: float = 10.0, host: str = "127.0.0.1", browsers: int = BROWSERS
) -> dict[str, Any]:
    """Measure; ``fill_s`` lets the 10 s window fill before measuring; ``browsers`` is the
    number of browser contexts connected while the console's CPU is measured."""
    if not 0 < seconds <= 120 or not 0 <= fill_s <= 60:
        raise DriverError(
            f"seconds must be in (0, 120] and fill in [0, 60], got {seconds}, {fill_s}"
        )
    if not 1 <= browsers <= 8:
        raise DriverError(f"browsers must be in 1..8, got {browsers}")
    if not host.startswith("127."):
        raise DriverError(f"the console bench only runs on loopback, got {host}")
    if not CHROMIUM.exists():
        raise DriverError(f"the console bench needs Chromium at {CHROMIUM}")
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as workdir:
        emulator, endpoints = start_emulator(2, 2000, host, workdir)
        console = None
        try:
            console, url = _start_console(endpoints, workdir)
            base, _, token = url.partition("/?token=")
            wait_http(url)
            channels, frame_hz = _channels(base, token)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(
                    executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS)
                )
                try:
                    first = _open_scope(browser, base, token, channels)
                    time.sleep(fill_s)
                    cpu0, wall0 = cpu_seconds(console.pid), time.perf_counter()
                    one = _measure_page(first, seconds)
                    cpu1, wall1 = cpu_seconds(console.pid), time.perf_counter()
                    every = one
                    if browsers > 1:
                        others = [
                            _open_scope(browser, base, token, channels) for _ in range(browsers - 1)
                        ]
                        time.sleep(min(fill_s, 2.0))
                        cpu0, wall0 = cpu_seconds(console.pid), time.perf_counter()
                        every = _measure_page(first, seconds)
                        cpu1, wall1 = cpu_seconds(console.pid), time.perf_counter()
                        for page in others:
                            page.context.close()
                finally:
                    browser.close()
        finally:
            for proc in (console, emulator):
                if proc is not None:
                    proc.end()
    cpu = None if cpu0 is None or cpu1 is None else 100.0 * (cpu1 - cpu0) / (wall1 - wall0)
    return {
        **one,
        "server_cpu_percent": cpu,
        "server_cpu_s": None if cpu0 is None or cpu1 is None else cpu1 - cpu0,
        "browsers": browsers,
        "scope_fps_with_all_browsers": every["scope_fps"],
        "e2e_latency_ms_with_all_browsers": every["e2e_latency_ms"],
        "e2e_stages_ms_with_all_browsers": every["e2e_stages_ms"],
        "server_frame_period_ms": 1e3 / frame_hz,
        "channels": len(channels),
        "rate_hz_per_channel": 1000.0,
        "window_s": 10.0,
        "seconds": seconds,
        "fill_s": fill_s,
        "target": {"e2e_latency_ms_p99_below": 50.0, "scope_fps_at_least": 50.0},
    }
