"""``jimi bench hop-panel``: hop runs started from the console's hop panel, as an operator
starts them, and how well the controller keeps up there.

It starts ``jimi console --scenario S`` (its own emulator and motion capture, as ``make
run`` does), takes control over the websocket as a browser would and starts ``--runs`` hop
runs of ``--seconds`` one after the other, each with ``hop_start`` and its ``hop_report``.
No browser draws: the figures are the console's own.

Keys: ``runs`` (one record per run: ``fell``, ``ended``, ``seconds`` hopped, ``hop_hz``,
``stance_fraction``, ``control_hz`` (controller ticks per second of the run),
``stale_share`` (the frames skipped because they were more than 3 ms old when read, over all
frames of both boards the controller read; null without that count), ``start_s`` (from
``hop_start`` to its reply), ``error``), ``completed`` (runs that hopped their whole
``--seconds`` without a fall), ``completed_ratio``, ``control_hz_median``,
``stale_share_median``, ``start_s_median`` and ``cpu_percent: {console, emulator,
controller}`` (the console's and the emulator's from each ``hop_start`` reply to its
``hop_report``; the controller's over its own runs, from holding the boards to the end, as
its report says; null when it runs inside the console's process).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Final

from bench.embedded import emulator_pid, start_embedded_console
from bench.wire import cpu_seconds
from console.errors import ConsoleError
from console.page_client import PageClient, ws_url
from drivers.errors import DriverError

#: The scenarios the hop panel runs (the console's twin mount decides which controller).
HOP_SCENARIOS: Final = ("jimi", "boom")
#: Left to settle after the console listens (the boards' first frames, the robot in its cradle).
SETTLE_S: Final = 2.0
#: Beyond a run's own seconds, how long its report may take to come (start, STOP, report) [s].
REPORT_GRACE_S: Final = 30.0
#: Pause between runs: the boards disarmed, the cradle puts the robot back [s].
BETWEEN_RUNS_S: Final = 1.0


def _ask(page: PageClient, kind: str, timeout: float, **fields: Any) -> dict[str, Any]:
    """Send a request; its reply (``ConsoleError`` if refused or late)."""
    reply = page.request(kind, timeout, **fields)
    if not reply.get("ok"):
        raise ConsoleError("REFUSED", f"{kind} refused: {reply.get('error')}")
    return reply


def _median(values: list[float | None]) -> float | None:
    """The median of the values that are there (None when none is)."""
    present = [v for v in values if v is not None]
    return statistics.median(present) if present else None


def _cpu(pid: int | None) -> float:
    """CPU seconds of process ``pid`` so far (0.0 for none, or one gone)."""
    seconds = cpu_seconds(pid) if pid is not None else None
    return seconds or 0.0


def _run_record(report: dict[str, Any], reason: str, start_s: float) -> dict[str, Any]:
    ticks = int(report.get("ticks", 0))
    stale = int(report.get("stale_frames_skipped", 0))
    offered = int(report.get("frames_offered", 0))
    seconds = float(report.get("seconds", 0.0))
    return {
        "fell": bool(report.get("fell")),
        "ended": reason,
        "seconds": seconds,
        "hop_hz": report.get("hop_hz"),
        "stance_fraction": report.get("stance_fraction"),
        "control_hz": ticks / seconds if seconds > 0 else 0.0,
        "stale_share": stale / offered if offered else None,
        "start_s": start_s,
        "error": report.get("error"),
    }


def run_hop_panel_bench(
    seconds: float = 20.0, scenario: str = "jimi", runs: int = 3
) -> dict[str, Any]:
    """Start ``jimi console --scenario scenario`` and hop ``runs`` times from its panel."""
    if not 2.0 <= seconds <= 600.0:
        raise DriverError(f"--seconds must be in [2, 600], got {seconds:g}")
    if scenario not in HOP_SCENARIOS:
        raise DriverError(f"--scenario must be one of {', '.join(HOP_SCENARIOS)}, got {scenario!r}")
    if not 1 <= runs <= 50:
        raise DriverError(f"--runs must be in [1, 50], got {runs}")
    records: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="jimi-bench-hop-panel-") as work:
        child, url = start_embedded_console(scenario, Path(work))
        try:
            page = PageClient(ws_url(url))
            try:
                time.sleep(SETTLE_S)
                _ask(page, "take_control", 5.0)
                emulator = emulator_pid(child.pid)
                cpu = {"console": 0.0, "emulator": 0.0}
                own_cpu_s = own_wall_s = 0.0
                busy_s = 0.0
                for _ in range(runs):
                    began = time.monotonic()
                    _ask(page, "hop_start", 60.0, seconds=seconds)
                    start_s = time.monotonic() - began
                    c0 = _cpu(child.pid), _cpu(emulator)
                    w0 = time.monotonic()
                    done = page.wait(
                        lambda m: m.get("type") == "hop_report",
                        seconds + REPORT_GRACE_S,
                        "hop_report",
                    )
                    busy_s += time.monotonic() - w0
                    c1 = _cpu(child.pid), _cpu(emulator)
                    cpu["console"] += c1[0] - c0[0]
                    cpu["emulator"] += c1[1] - c0[1]
                    report = done["report"]
                    # A controller in a process of its own reports its CPU itself: it has
                    # exited by the time its report arrives here.
                    own = report.get("controller_process")
                    if isinstance(own, dict):
                        own_cpu_s += float(own["cpu_s"])
                        own_wall_s += float(own["wall_s"])
                    records.append(_run_record(report, str(done["reason"]), start_s))
                    time.sleep(BETWEEN_RUNS_S)
            finally:
                page.close()
        finally:
            child.end()
    completed = [r for r in records if not r["fell"] and r["seconds"] >= 0.98 * seconds]
    return {
        "scenario": scenario,
        "seconds": seconds,
        "runs": records,
        "completed": len(completed),
        "completed_ratio": len(completed) / len(records),
        "control_hz_median": statistics.median(r["control_hz"] for r in records),
        "stale_share_median": _median([r["stale_share"] for r in records]),
        "start_s_median": statistics.median(r["start_s"] for r in records),
        "cpu_percent": {
            "console": 100.0 * cpu["console"] / busy_s,
            "emulator": 100.0 * cpu["emulator"] / busy_s,
            # Over its own run (from holding the boards to the run's end), as it reports it.
            "controller": 100.0 * own_cpu_s / own_wall_s if own_wall_s > 0 else None,
        },
    }
