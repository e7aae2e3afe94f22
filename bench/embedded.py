"""``jimi bench embedded``: the telemetry rate that ``jimi console`` (``make run``) gets from
its own emulator, and what the console and the emulator cost.

It starts ``jimi console --scenario S`` (no ``--boards``: the emulator is its own) as an
operator would, lets it settle, and counts every board's frames over ``--seconds`` through
``GET /api/boards``, against the rate the boards' broadcast period asks for. No browser is
connected: the figures are the console's and the emulator's alone.

Keys: ``telemetry_hz: {BOARD: rate}`` (frames per second of the boards' own clock, from the
counters and the newest frame read together, so the HTTP requests' timing does not enter),
``board_time_per_wall`` (how fast the boards' clock ran against this host's wall clock: 1
when the emulator kept real time), ``expected_hz`` (from the boards' ``bcast_period``),
``rate_ratio`` (the slowest board's rate over ``expected_hz``), ``lost_frames`` (sequence
gaps the driver counted), ``cpu_percent: {console, emulator}`` (each process's CPU over wall
time; ``emulator`` is null when it runs inside the console's process), ``emulator_process``
(true when the console's emulator is a child process of its own).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any, Final

from backend.child_process import ChildProcess, ChildProcessStartError
from bench.console import wait_http
from bench.wire import cpu_seconds
from console.serve import start_console_process
from drivers.errors import DriverError
from sim.scenarios import SCENARIOS

#: The console's start, MuJoCo and pinocchio imported twice (console and emulator) [s].
START_TIMEOUT_S: Final = 90.0
#: Left to settle after the console listens (the boards' first frames, the twin's scene) [s].
SETTLE_S: Final = 2.0
#: One unit of ``bcast_period`` [us] (the board broadcasts every that many half-milliseconds).
BCAST_UNIT_US: Final = 500.0


def boards_of(url: str) -> list[dict[str, Any]]:
    """``GET /api/boards`` of the console at ``url`` (its page's URL, with the token)."""
    base, token = url.split("/?token=", 1)
    with urllib.request.urlopen(f"{base}/api/boards?token={token}", timeout=5.0) as reply:
        boards: list[dict[str, Any]] = json.load(reply)["boards"]
    return boards


def _children(pid: int) -> list[int]:
    """The process ids whose parent is ``pid`` (Linux /proc; empty elsewhere)."""
    found = []
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parent = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if parent == pid:
                found.append(int(entry))
    return found


def emulator_pid(console_pid: int) -> int | None:
    """The console's emulator child, if it has one (multiprocessing's resource tracker is a
    child too, and costs nothing: the busiest child is the emulator)."""
    best: tuple[float, int] | None = None
    for child in _children(console_pid):
        spent = cpu_seconds(child)
        if spent is not None and (best is None or spent > best[0]):
            best = (spent, child)
    return best[1] if best is not None else None


def start_embedded_console(scenario: str, work: Path) -> tuple[ChildProcess, str]:
    """``jimi console --scenario scenario`` with its own emulator, as ``make run`` starts it
    (flash, state and audit log under ``work``): the process and its page's URL, once it
    serves HTTP (``DriverError`` if it does not start)."""
    extra = [
        "--scenario", scenario, "--flash-dir", str(work / "flash"),
        "--state-dir", str(work / "state"),
    ]  # fmt: skip
    try:
        child, url = start_console_process((), work / "audit.log", START_TIMEOUT_S, extra)
    except ChildProcessStartError as err:
        raise DriverError(str(err)) from err
    try:
        wait_http(url)
    except BaseException:
        child.end()
        raise
    return child, url


def run_embedded_bench(seconds: float = 10.0, scenario: str = "jimi") -> dict[str, Any]:
    """Run ``jimi console --scenario scenario`` and measure its boards' telemetry rate."""
    if not 1.0 <= seconds <= 600.0:
        raise DriverError(f"--seconds must be in [1, 600], got {seconds:g}")
    if scenario not in SCENARIOS:
        raise DriverError(f"--scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    with tempfile.TemporaryDirectory(prefix="jimi-bench-embedded-") as work:
        child, url = start_embedded_console(scenario, Path(work))
        try:
            time.sleep(SETTLE_S)
            emulator = emulator_pid(child.pid)
            before = boards_of(url)
            wall0 = time.monotonic()
            cpu0 = cpu_seconds(child.pid), cpu_seconds(emulator) if emulator else None
            time.sleep(seconds)
            after = boards_of(url)
            wall1 = time.monotonic()
            cpu1 = cpu_seconds(child.pid), cpu_seconds(emulator) if emulator else None
        finally:
            child.end()
    elapsed = wall1 - wall0
    rates: dict[str, float] = {}
    spans: list[float] = []
    for a, b in zip(before, after, strict=True):
        if a["frame"] is None or b["frame"] is None:
            raise DriverError(f"{b['name']} sent no telemetry to the console")
        span = (b["frame"]["values"]["board_time_us"] - a["frame"]["values"]["board_time_us"]) / 1e6
        if span <= 0:
            raise DriverError(f"{b['name']}'s telemetry did not advance in {elapsed:.1f} s")
        # The frames counted up to the newest one: the counter and the frame are read together.
        rates[b["name"]] = (b["counters"]["frames"] - a["counters"]["frames"]) / span
        spans.append(span)
    periods = {b["config"]["bcast_period"] for b in after if b.get("config")}
    # One period for every board (0 would mean no broadcast: then there is nothing to expect).
    expected = (
        1e6 / (periods.pop() * BCAST_UNIT_US) if len(periods) == 1 and 0 not in periods else None
    )

    def cpu(index: int) -> float | None:
        a, b = cpu0[index], cpu1[index]
        return 100.0 * (b - a) / elapsed if a is not None and b is not None else None

    return {
        "scenario": scenario,
        "seconds": elapsed,
        "boards": len(rates),
        "telemetry_hz": rates,
        "board_time_per_wall": min(spans) / elapsed,
        "expected_hz": expected,
        "rate_ratio": min(rates.values()) / expected if expected and rates else None,
        "lost_frames": sum(
            b["counters"]["lost"] - a["counters"]["lost"]
            for a, b in zip(before, after, strict=True)
        ),
        "cpu_percent": {"console": cpu(0), "emulator": cpu(1)},
        "emulator_process": emulator is not None,
    }
