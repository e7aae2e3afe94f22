"""What the machine did to a core during a benchmark: a cyclictest-like probe in its own process.

A loop turn that reads milliseconds of its thread's CPU may be the program's work or the
machine's: this guest kernel charges an interrupt handled while a thread runs to that thread,
and the hypervisor can stop a virtual core outright. A separate process (no GIL shared with
the loop) tells the two apart by doing almost nothing, on time, for the whole run:

- ``sleep`` (the one the flow bench uses): it sleeps to a deadline every ``period`` and
  records how late it woke. It asks for a real-time priority (``SCHED_FIFO``, where allowed),
  so it takes its core the moment its timer fires: no task's work can make it late, only
  what stops the core itself (interrupts, the kernel, the hypervisor) can. It uses almost no
  CPU, but each wake-up preempts whatever runs there: on the loop's core, with other work
  waiting for that core, the loop then loses the core to that work more often (measured in
  docs/flow-bench.md), so the flow bench puts it beside the loop's core by default.
- ``busy``: it runs a fixed small unit of work back to back at normal priority and records
  how long each took. It competes for the core with the loop and the emulator, so its stalls
  include theirs, and it takes CPU from them: kept to show why the sleeping one is used.

A stall is a wake-up later than ``stall_s`` after its deadline (``sleep``: the span from the
deadline to the wake-up) or a unit that took longer than ``stall_s`` (``busy``: the unit's
span). Lateness goes into a bounded histogram (``bench.spread``), the stalls' spans into a
bounded list; times are ``time.monotonic`` (``CLOCK_MONOTONIC``, the same in every process,
and ``time.perf_counter`` on Linux).

Run as ``python -m bench.jitter_probe MODE PERIOD_US``: it prints ``{"probe": "ready", ...}``,
reads one line ``START END`` (monotonic seconds), probes from START to END and prints one
JSON record ``{"probe": "done", ...}``.
"""

from __future__ import annotations

import bisect
import contextlib
import gc
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Final

from backend.child_process import ChildProcess, ChildProcessStartError, json_record
from bench.spread import Spread
from drivers.errors import DriverError

MODES: Final = ("sleep", "busy")
#: The sleeping probe's period [s]: a stall of B shows as at least B - period of lateness.
PERIOD_S: Final = 0.0005
#: Lateness (or a unit's length) over which a span is listed as a stall [s].
STALL_S: Final = 0.00025
#: At most this many stalls are listed (the count and the longest stay exact beyond).
MAX_STALLS: Final = 20_000
#: The ``busy`` probe's unit: iterations of a small pure-Python loop (tens of microseconds).
UNIT_ITERATIONS: Final = 300
#: How long the probe's process may take to start and to report [s].
START_TIMEOUT_S: Final = 30.0
#: The real-time priority asked for (low: above every normal task, below the kernel's own).
FIFO_PRIORITY: Final = 10


@dataclass(frozen=True, slots=True)
class ProbeReport:
    """What the probe saw over its window."""

    mode: str
    """``sleep`` or ``busy``."""
    realtime: bool
    """True when it ran at a real-time priority (``SCHED_FIFO``)."""
    period_s: float
    """The ``sleep`` probe's period [s]."""
    cores: tuple[int, ...]
    """The cores it was allowed on."""
    samples: int
    """Wake-ups (``sleep``) or units (``busy``) in the window."""
    late_p50_s: float
    """Median lateness (``sleep``) or unit length (``busy``) [s]."""
    late_p99_s: float
    """Its 99th percentile [s]."""
    longest_stall_s: float
    """The longest lateness or unit [s]."""
    over_1ms: int
    """Stalls longer than 1 ms."""
    over_2ms: int
    """Stalls longer than 2 ms."""
    stalls: tuple[tuple[float, float], ...]
    """Spans (began [monotonic s], length [s]) over ``STALL_S``, the first ``MAX_STALLS``."""
    stalls_dropped: int
    """Stalls over ``STALL_S`` past the list's bound."""
    first_dropped: float | None
    """When the first stall past the list's bound began [monotonic s]; None if none was
    dropped. Spans after it can no longer be set beside the probe's stalls."""


def check_probe(mode: str, period_s: float) -> None:
    """DriverError unless ``mode`` is one of ``MODES`` and ``period_s`` is 0.1-10 ms."""
    if mode not in MODES:
        raise DriverError(f"the jitter probe's mode must be one of {MODES}, got {mode!r}")
    if not 0.0001 <= period_s <= 0.01:
        raise DriverError(f"the probe's period must be 0.1-10 ms, got {period_s * 1e3:g} ms")


def overlap_s(began: float, length: float, stalls: list[tuple[float, float]]) -> float:
    """Time [s] the span ``[began, began + length]`` shares with ``stalls`` (sorted by start,
    not overlapping one another, as one probe's spans are)."""
    end = began + length
    at = bisect.bisect_left(stalls, (began, 0.0))
    if at:
        at -= 1  # the stall that began before the span may reach into it
    shared = 0.0
    while at < len(stalls) and stalls[at][0] < end:
        start, span = stalls[at]
        shared += max(0.0, min(end, start + span) - max(began, start))
        at += 1
    return shared


def pauses_against_stalls(
    pauses: list[tuple[float, float, float]],
    stalls: list[tuple[float, float]],
    over_s: float = 0.002,
    stall_over_s: float = 0.001,
    until: float | None = None,
) -> dict[str, int]:
    """The loop's ``pauses`` (began, length, the loop thread's CPU in it) over ``over_s`` set
    beside the probe's ``stalls`` (began, length).

    ``pauses``: how many there are; ``with_stall``: how many share time with a stall longer
    than ``stall_over_s``; ``explained``: how many of those would have been no longer than
    ``over_s`` without the time they share with those stalls (the machine took the rest;
    shorter stalls are the probe's ordinary jitter and explain nothing). The ``cpu_`` figures
    are the same for the pauses whose CPU alone is over ``over_s`` (the turns that look like
    the program's own work), judged by that CPU less the stalls' time (this kernel charges
    what stopped the thread to its CPU). ``until``: only the pauses that ended before it
    count (the probe's stalls are listed up to then).
    """
    long = sorted(s for s in stalls if s[1] > stall_over_s)
    counts = dict.fromkeys(
        ("pauses", "with_stall", "explained", "cpu_pauses", "cpu_with_stall", "cpu_explained"), 0
    )
    for began, length, cpu in pauses:
        if length <= over_s or (until is not None and began + length >= until):
            continue
        shared = overlap_s(began, length, long)
        stalled = shared > 0.0
        counts["pauses"] += 1
        counts["with_stall"] += stalled
        counts["explained"] += stalled and length - shared <= over_s
        if cpu > over_s:
            counts["cpu_pauses"] += 1
            counts["cpu_with_stall"] += stalled
            counts["cpu_explained"] += stalled and cpu - shared <= over_s
    return counts


def _realtime() -> bool:
    """Ask for ``SCHED_FIFO``; False where it is refused (no privilege) or missing."""
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:
        return False
    try:
        setter(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
    except OSError:
        return False
    return True


def _ordinary() -> None:
    """Back to ``SCHED_OTHER`` (where it was ``SCHED_FIFO``): what follows the window is no
    measurement, and at a real-time priority building and printing the report (some 25 ms
    of CPU for a few thousand stalls) held the core from the loop for that long."""
    setter = getattr(os, "sched_setscheduler", None)
    if setter is not None:
        with contextlib.suppress(OSError):
            setter(0, os.SCHED_OTHER, os.sched_param(0))


def _unit(n: int) -> int:
    """A fixed small unit of pure-Python work."""
    total = 0
    for i in range(n):
        total += i * i
    return total


def probe(
    mode: str, period_s: float, start: float, end: float, realtime: bool = True
) -> dict[str, Any]:
    """Probe this process's core(s) from ``start`` to ``end`` (monotonic s); the record.

    ``realtime``: the ``sleep`` probe asks for ``SCHED_FIFO`` (for the calling thread). A
    ``start`` already past when it is read starts the grid one period from now: the time
    spent getting here is not a stall.
    """
    realtime = _realtime() if realtime and mode == "sleep" else False
    late = Spread(over_s=0.002)
    stalls: list[tuple[float, float]] = []
    dropped = over_1ms = 0
    first_dropped: float | None = None
    clock = time.monotonic

    def stalled(at: float, span: float) -> None:
        """Note a stall over ``STALL_S`` (called only for those: the loops stay light)."""
        nonlocal dropped, over_1ms, first_dropped
        over_1ms += span > 0.001
        if len(stalls) < MAX_STALLS:
            stalls.append((at, span))
            return
        first_dropped = at if first_dropped is None else first_dropped
        dropped += 1

    while clock() < start:
        time.sleep(min(0.01, max(0.0, start - clock())))
    if mode == "sleep":
        deadline = max(start, clock()) + period_s
        while deadline < end:
            left = deadline - clock()
            if left > 0:
                time.sleep(left)
            woke = clock()
            lateness = woke - deadline
            late.add(lateness, deadline)
            if lateness > STALL_S:
                stalled(deadline, lateness)
            # The next deadline on the grid after this wake-up: a stall skips missed ones.
            deadline += period_s * max(1, int((woke - deadline) / period_s) + 1)
    else:
        began = clock()
        while began < end:
            _unit(UNIT_ITERATIONS)
            done = clock()
            took = done - began
            late.add(took, began)
            if took > STALL_S:
                stalled(began, took)
            began = done
    if realtime:
        _ordinary()
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return {
        "probe": "done",
        "mode": mode,
        "realtime": realtime,
        "period_s": period_s,
        "cores": cores,
        "samples": late.count,
        "late_p50_s": late.quantile(0.5),
        "late_p99_s": late.quantile(0.99),
        "longest_stall_s": late.max_s,
        "over_1ms": over_1ms,
        "over_2ms": late.over,
        "stalls": stalls,
        "stalls_dropped": dropped,
        "first_dropped": first_dropped,
    }


def report_from(record: dict[str, Any]) -> ProbeReport:
    """The probe's ``done`` record as a ``ProbeReport``."""
    return ProbeReport(
        mode=str(record["mode"]),
        realtime=bool(record["realtime"]),
        period_s=float(record["period_s"]),
        cores=tuple(int(c) for c in record["cores"]),
        samples=int(record["samples"]),
        late_p50_s=float(record["late_p50_s"]),
        late_p99_s=float(record["late_p99_s"]),
        longest_stall_s=float(record["longest_stall_s"]),
        over_1ms=int(record["over_1ms"]),
        over_2ms=int(record["over_2ms"]),
        stalls=tuple((float(b), float(d)) for b, d in record["stalls"]),
        stalls_dropped=int(record["stalls_dropped"]),
        first_dropped=None if record["first_dropped"] is None else float(record["first_dropped"]),
    )


class JitterProbe:
    """The probe's process: start it (``mode`` one of ``MODES``), give it its window with
    ``begin``, take its ``report`` after the window; ``end`` stops it whatever happened."""

    def __init__(self, mode: str = "sleep", period_s: float = PERIOD_S) -> None:
        check_probe(mode, period_s)
        self.mode = mode
        cmd = [sys.executable, "-m", "bench.jitter_probe", mode, str(round(period_s * 1e6))]
        try:
            self._child = ChildProcess(cmd, name="the jitter probe", stdin=True)
        except ChildProcessStartError as err:
            raise DriverError(str(err)) from err
        self._end = 0.0
        try:
            self._child.ready(lambda line: json_record(line, "probe"), START_TIMEOUT_S)
        except ChildProcessStartError as err:
            self._child.end()
            raise DriverError(str(err)) from err
        except BaseException:
            self._child.end()
            raise

    @property
    def pid(self) -> int:
        """The probe's process id (to pin it)."""
        return self._child.pid

    def begin(self, start: float, end: float) -> None:
        """Probe from ``start`` to ``end`` (``time.monotonic`` seconds)."""
        self._end = end
        try:
            self._child.send(f"{start!r} {end!r}")
        except ChildProcessStartError as err:
            raise DriverError(str(err)) from err

    def report(self) -> ProbeReport:
        """What it saw (waits for the window's end); DriverError if it said nothing."""
        wait = max(0.0, self._end - time.monotonic()) + START_TIMEOUT_S
        deadline = time.monotonic() + wait
        while (left := deadline - time.monotonic()) > 0:
            line = self._child.line(left)
            if line is None:
                break
            record = json_record(line, "probe")
            if record is not None and record["probe"] == "done":
                return report_from(record)
        raise DriverError(self._child.failure("gave no report"))

    def end(self) -> None:
        """Stop the probe's process (idempotent)."""
        self._child.end()


def main(argv: list[str]) -> int:
    """The probe's process: ``MODE PERIOD_US``, then the window on stdin."""
    mode, period_us = argv[0], int(argv[1])
    gc.disable()  # nothing here may pause for its own garbage (this process only)
    # At its real-time priority before it waits for its window, so it reads the window at
    # once; probe() asks again (the same setting, for the same thread).
    if mode == "sleep":
        _realtime()
    print(json.dumps({"probe": "ready", "mode": mode}), flush=True)
    line = sys.stdin.readline().split()
    if len(line) != 2:
        print(f"the probe needs 'START END' on stdin, got {line!r}", file=sys.stderr)
        return 2
    start, end = float(line[0]), float(line[1])
    print(json.dumps(probe(mode, period_us * 1e-6, start, end)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
