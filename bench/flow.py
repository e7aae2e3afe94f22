"""``jimi bench flow``: latency from datagram arrival to the observer's power terms.

Two emulated boards (another process) broadcast at 2 kHz while sine-bouncing; each frame
enters a dataflow graph as a source, runs through the observer and the power balance as
inline flows, and is recorded to an .rrd file with its power terms. Latency is the driver's
arrival timestamp to the moment the power terms are out.

A pause is a stretch in which the host loop could not take in anything new: no datagram read,
no flow run for it, no task woken (a garbage collection, a burst of datagrams, the OS taking
the CPU away). Two views of it, and the longest pause is the longer of their worst:

- ``loop_turn_ms``: the loop's own turns, from one poll of its sockets to the next
  (``bench.loop_watch``), the whole stretch however it began;
- ``pause_ms``: how late a 1 ms ticker on the same loop wakes. It misses the part of a stall
  before its deadline, but also sees the OS waking the loop late from an idle poll.

Latency starts when the driver reads the datagram, so the time it waited in the socket while
the loop was busy is in ``sample_to_power_us`` (from the board's sample stamp) instead.
``cpu_per_frame_us`` is the loop thread's CPU time (``time.thread_time``) for one frame's chain
(flows, observer, power terms, recorder rows), apart from the decode before it;
``loop_cpu_per_frame_us`` is all of the loop thread's CPU over the run divided by the frames.
``long_turns`` says what filled the turns over 2 ms: the loop thread's CPU, its wait in the
OS's run queue (preempted) and the frames it handled, as means, with how many were mostly one
or the other.
``loop_turn_cpu_ms`` is the loop thread's CPU in each turn, the work in it apart from any
wait to run. Every figure is counted in bounded bins (``bench.spread``), whatever --seconds.

Where the machine has 2 cores or more, the host's loop runs on one core and the emulator (the
boards' stand-in) with the recorder's writer on the others (``bench.affinity`` says why);
``cpu_affinity`` reports the cores each was left on, read back from the OS, and
``cpu_pinned`` whether they were pinned (``affinity=False``: wherever the OS puts them).
``machine`` says how busy the whole machine was over the window (cores busy, the bench's own
share of them, the rest, the hypervisor's steal, the load average): read the pauses beside it.
It also holds what a jitter probe (``bench.jitter_probe``: a real-time process that sleeps
0.5 ms at a time, beside the loop's core) went through, and how many of the loop's turns over
2 ms shared time with the probe's stalls (``loop_pauses_with_probe_stall``; the ``loop_cpu_``
figures for the turns with over 2 ms of the loop's own CPU): the machine's stalls, not ours.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import tempfile
import time
from dataclasses import fields, replace
from operator import attrgetter
from pathlib import Path
from typing import Any

from backend.dataflow import Graph
from backend.observer import HypoSeaObserver, ObserverParams, PowerTerms, power_terms
from bench.affinity import (
    CpuPlan,
    available_cpus,
    pin_process,
    plan_cpus,
    process_cpus,
    this_thread_on,
)
from bench.handle_times import HandleTrace, LongTurn
from bench.jitter_probe import (
    PERIOD_S,
    JitterProbe,
    ProbeReport,
    check_probe,
    pauses_against_stalls,
)
from bench.loop_watch import LoopWatch
from bench.machine_load import machine_load, read_cpu_times
from bench.spread import Spread
from bench.turn_times import TurnTimes
from bench.wire import cpu_seconds, start_emulator
from console.recorder import Recorder
from drivers.client import BoardNetwork, TelemetryFrame, monotonic_us, stop_boards
from drivers.errors import DriverError
from drivers.messages import InputMode

POWER_FIELDS = tuple(f.name for f in fields(PowerTerms))
_power_values = attrgetter(*POWER_FIELDS)
#: Telemetry period at 2 kHz.
DT_S = 5e-4
TICK_S = 0.001


async def _measure(
    endpoints: list[tuple[str, str, int]],
    seconds: float,
    record_to: Path | None,
    plan: CpuPlan | None,
    emulator_pid: int,
    probe: JitterProbe | None = None,
    trace_handles: bool = False,
) -> dict[str, Any]:
    network = await BoardNetwork.open("127.0.0.1")
    # Every figure below is counted in bounded bins (1 us wide, the max exact): a list of one
    # float per frame or tick would grow with --seconds, and its growth (reallocations, fresh
    # pages) would land in the very turns measured.
    latencies = Spread()  # [s]
    from_sample = Spread()
    pauses = Spread()
    tick_cpu = Spread()
    frame_cpu = Spread()
    thread_time = time.thread_time
    # Garbage collections during the measurement: (start, duration, generation).
    collections: list[tuple[float, float, int]] = []
    gc_started = [0.0]

    def gc_watch(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            gc_started[0] = time.perf_counter()
        else:
            t = gc_started[0]
            collections.append((t, time.perf_counter() - t, int(info["generation"])))

    recorder = Recorder(record_to) if record_to else None
    writer_cpus: list[int] | None = None
    try:
        if recorder is not None:
            if plan is not None:
                pin_process(recorder.writer_pid, plan.writer)
            writer_cpus = process_cpus(recorder.writer_pid)
        host_cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        async with Graph() as graph:
            clients = []
            for name, host, port in endpoints:
                client = network.board(host, port, name=name)
                client.start()
                config = await client.request_config()
                await client.write_config(
                    replace(config, bcast_period=1, input_mode=InputMode.SINE_BOUNCE)
                )
                await client.move()
                clients.append(client)
                source = graph.source(f"{name}.telemetry")
                observer = HypoSeaObserver(ObserverParams())

                def estimate(frame: TelemetryFrame, observer: HypoSeaObserver = observer) -> Any:
                    return observer.update(frame.telemetry, DT_S)

                est = graph.flow(estimate, inputs=[source], name=f"{name}.estimate")
                power = graph.flow(
                    lambda e, p=observer.params: power_terms(e, p),
                    inputs=[est],
                    name=f"{name}.power",
                )

                def done(terms: PowerTerms, source: Any = source, name: str = name) -> None:
                    frame: TelemetryFrame = source.value
                    now_us = monotonic_us()
                    latencies.add((now_us - frame.host_time_us) * 1e-6)
                    from_sample.add((now_us - frame.board_time_us) * 1e-6)
                    if recorder is not None:
                        values = _power_values(terms)
                        recorder.add(
                            name, "power", POWER_FIELDS, frame.board_time_us, frame.seq,
                            frame.host_time_us, values,
                        )  # fmt: skip

                graph.subscribe(power, done)

                def feed(
                    frame: TelemetryFrame,
                    push: Any = source.push,
                    add_frame: Any = recorder.add_frame if recorder is not None else None,
                ) -> None:
                    started = thread_time()
                    push(frame)
                    if add_frame is not None:
                        add_frame(frame)
                    frame_cpu.add(thread_time() - started)

                client.subscribe(feed)
            await asyncio.sleep(0.5)  # warm up: the filters settle, the caches fill
            # What start-up built (modules, graph, clients) never dies: out of the collector's
            # way, so a collection walks only what the steady flow allocates.
            gc.collect()
            gc.freeze()
            for figures in (latencies, from_sample, frame_cpu):
                figures.clear()
            loop = asyncio.get_running_loop()
            trace = HandleTrace(loop) if trace_handles else None
            watch = LoopWatch(loop, items=lambda: frame_cpu.count, trace=trace)
            gc_before = _gc_totals()
            before = [c.counters() for c in clients]
            writer_pid = recorder.writer_pid if recorder is not None else None
            writer0 = cpu_seconds(writer_pid) if writer_pid is not None else None
            emulator0 = cpu_seconds(emulator_pid)
            machine0 = read_cpu_times()
            cpu0, wall0 = time.process_time(), time.perf_counter()
            loop_cpu0 = thread_time()
            end = wall0 + seconds
            # perf_counter and monotonic are one clock on Linux; the offset keeps them one
            # wherever they are not.
            to_monotonic = time.monotonic() - time.perf_counter()
            gc.callbacks.append(gc_watch)
            try:
                # Inside the try: the collector is frozen, and a refusal here must thaw it.
                if probe is not None:
                    probe.begin(wall0 + to_monotonic, end + to_monotonic)
                watch.start()
                while (now := time.perf_counter()) < end:
                    busy = time.thread_time()
                    await asyncio.sleep(TICK_S)
                    pauses.add(time.perf_counter() - now - TICK_S, now)
                    # CPU the loop's thread spent within the tick: a stall of our own making
                    # (a long write, a collection) shows here; a busy machine does not.
                    tick_cpu.add(time.thread_time() - busy, now)
            finally:
                watch.stop()
                gc.callbacks.remove(gc_watch)
                gc.unfreeze()
            loop_cpu = thread_time() - loop_cpu0
            # Frames keep arriving until the clients stop: only those inside the window count.
            frames = frame_cpu.count
            powered = latencies.count
            lat, sampled = _spread(latencies, 1e6), _spread(from_sample, 1e6)
            per_frame = _spread(frame_cpu, 1e6)
            cpu1, wall1 = time.process_time(), time.perf_counter()
            machine1 = read_cpu_times()
            emulator1 = cpu_seconds(emulator_pid)
            writer1 = cpu_seconds(writer_pid) if writer_pid is not None else None
            gc_after = _gc_totals()
            after = [c.counters() for c in clients]
            stats = graph.stats()
            # The window is over: the probe has ended it too and reports at once.
            seen = probe.report() if probe is not None else None
            # The measurement is done; a busy emulator missing a STOP changes no figure (it
            # is terminated next), so report it rather than lose the run.
            stopped = not await stop_boards(clients)
    finally:
        await network.close()
        if recorder is not None:
            recorder.close()
    # The bench's own CPU over the window: this process, the emulator and the writer.
    others = ((emulator0, emulator1), (writer0, writer1))
    own_cpu = cpu1 - cpu0 + sum(b - a for a, b in others if a is not None and b is not None)
    elapsed = wall1 - wall0
    flushes = recorder.flush_times if recorder is not None else []
    turns = watch.turns
    # What overlapped the longest pause is looked for in the window of whichever view saw it.
    worst_pause, worst_at = pauses.max_s, pauses.max_began
    if turns.max_s > worst_pause:
        worst_at, worst_end = turns.max_began, turns.max_began + turns.max_s
    else:
        worst_end = worst_at + TICK_S + worst_pause
    return {
        "latency_us": lat,
        # From the board's sample stamp (the emulator's clock is this host's monotonic one):
        # adds the emulator's own lateness and the time a datagram waited in the socket
        # before the loop read it, which latency_us (from the read) leaves out.
        "sample_to_power_us": sampled,
        "longest_pause_ms": max(worst_pause, turns.max_s) * 1e3,
        "pause_ms": {**_spread(pauses, 1e3), "over_2ms": pauses.over},
        "loop_turn_ms": {
            "p50": turns.quantile(0.5) * 1e3,
            "p99": turns.quantile(0.99) * 1e3,
            "max": turns.max_s * 1e3,
            "over_2ms": turns.over,
            "turns": turns.count,
        }
        if watch.available
        else None,
        "long_turns": turns.long_turns() if watch.available else None,
        # The loop thread's CPU time per turn: the work in it, apart from any wait to run.
        "loop_turn_cpu_ms": {**_spread(watch.cpu, 1e3), "over_1ms": watch.cpu.over}
        if watch.available
        else None,
        "cpu_per_frame_us": per_frame,
        "loop_cpu_per_frame_us": loop_cpu / frames * 1e6 if frames else None,
        # What overlapped the longest pause: a collection, a recorder write (its ms), neither.
        "longest_pause_with": {
            "gc_ms": [d * 1e3 for t, d, _ in collections if t < worst_end and t + d > worst_at],
            "recorder_write_ms": [
                d * 1e3 for t, d in flushes if t < worst_end and t + d > worst_at
            ],
        },
        "gc_ms_max": max((d for _, d, _ in collections), default=0.0) * 1e3,
        "loop_cpu_per_tick_ms": _spread(tick_cpu, 1e3),
        "cpu_s": cpu1 - cpu0,
        "stopped_cleanly": stopped,
        "power_terms_hz": powered / elapsed,
        "lost_frames": sum(a.lost - b.lost for a, b in zip(after, before, strict=True)),
        "faulted_flows": [f.name for f in stats.flows if f.faulted],
        "gc_collections": {g: gc_after[g] - gc_before[g] for g in gc_after},
        "cpu_percent": 100.0 * (cpu1 - cpu0) / elapsed,
        "recorder": {
            "frames": recorder.frames,
            "write_s": recorder.flush_s_total,
            # The writer's process: its CPU is part of what recording costs.
            "writer_cpu_percent": 100.0 * (writer1 - writer0) / elapsed
            if writer0 is not None and writer1 is not None
            else None,
        }
        if recorder is not None
        else None,
        "cpu_affinity": {"host": host_cpus, "writer": writer_cpus},
        **(
            {
                "long_turn_callbacks": _callbacks(trace.turns, trace.dropped),
                "busy_turn_callbacks": _callbacks(trace.busy_turns, trace.busy_dropped),
            }
            if trace
            else {}
        ),
        "machine": _machine(
            machine_load(machine0, machine1, own_cpu, wall1 - wall0),
            _against_probe(seen, watch, to_monotonic, wall0),
        ),
    }


def _machine(load: dict[str, Any] | None, against: dict[str, Any]) -> dict[str, Any] | None:
    """The machine's load with the probe's figures; None when there is neither (no /proc/stat
    and no probe)."""
    if load is None and not against:
        return None
    return {**(load or {}), **against}


def _callbacks(turns: list[LongTurn], dropped: int) -> dict[str, Any]:
    """The long turns' callbacks: per name, in how many turns it was the one with the most
    CPU, and its own CPU there [ms]; the turns themselves, the first few."""
    worst: dict[str, list[float]] = {}
    for turn in turns:
        if turn.top:
            name, _, cpu = turn.top[0]
            worst.setdefault(name, []).append(cpu * 1e3)
    return {
        "turns": len(turns),
        "dropped": dropped,
        "most_cpu_by": {
            name: {
                "turns": len(cpus),
                "cpu_ms_max": max(cpus),
                "cpu_ms_mean": sum(cpus) / len(cpus),
            }
            for name, cpus in sorted(worst.items(), key=lambda kv: -len(kv[1]))
        },
        "first": [
            {
                "wall_ms": t.wall_s * 1e3,
                "cpu_ms": t.cpu_s * 1e3,
                "callbacks": t.callbacks,
                "top": [[name, wall * 1e3, cpu * 1e3] for name, wall, cpu in t.top],
            }
            for t in turns[:20]
        ],
    }


def _against_probe(
    seen: ProbeReport | None, watch: LoopWatch, to_monotonic: float, began: float
) -> dict[str, Any]:
    """The jitter probe's figures, and the loop's turns over 2 ms set beside its stalls
    (``began``: the window's start, ``time.perf_counter`` s)."""
    if seen is None:
        return {}
    pauses = [(began + to_monotonic, length, cpu) for began, length, cpu in watch.long_spans()]
    against = pauses_against_stalls(pauses, list(seen.stalls), until=seen.first_dropped)
    # Without a real-time priority the probe is late whenever other work has its core: its
    # stalls are not the machine's, so they explain nothing.
    judged: dict[str, int | None] = (
        {k: against[k] for k in ("with_stall", "explained", "cpu_with_stall", "cpu_explained")}
        if seen.realtime
        else dict.fromkeys(("with_stall", "explained", "cpu_with_stall", "cpu_explained"))
    )
    return {
        "probe_mode": seen.mode,
        "probe_realtime": seen.realtime,
        "probe_period_us": seen.period_s * 1e6,
        "probe_cores": list(seen.cores),
        "probe_samples": seen.samples,
        "probe_late_us": {"p50": seen.late_p50_s * 1e6, "p99": seen.late_p99_s * 1e6},
        "probe_longest_stall_ms": seen.longest_stall_s * 1e3,
        "probe_stalls_over_1ms": seen.over_1ms,
        "probe_stalls_over_2ms": seen.over_2ms,
        "probe_stalls_dropped": seen.stalls_dropped,
        # How far into the window the probe's stalls are all listed [s]; None: all of it.
        # Only the loop's pauses that ended before then are set beside them.
        "probe_stalls_listed_s": None
        if seen.first_dropped is None
        else seen.first_dropped - (began + to_monotonic),
        "loop_pauses_over_2ms": watch.turns.over,
        # Of those (the first MAX_LONG_SPANS), how many share time with a probe stall over
        # 1 ms, and how many of them were no longer than 2 ms once those stalls are taken out
        # (None when the probe had no real-time priority).
        "loop_pauses_timed": against["pauses"],
        "loop_pauses_with_probe_stall": judged["with_stall"],
        "loop_pauses_explained_by_probe": judged["explained"],
        # The same for the turns with over 2 ms of the loop thread's own CPU (the ones that
        # look like work), judged by that CPU.
        "loop_cpu_pauses_over_2ms": against["cpu_pauses"],
        "loop_cpu_pauses_with_probe_stall": judged["cpu_with_stall"],
        "loop_cpu_pauses_explained_by_probe": judged["cpu_explained"],
    }


def _spread(durations: Spread | TurnTimes, unit: float) -> dict[str, float]:
    """p50, p99 (within a bin) and max (exact) of durations [s], times ``unit``."""
    return {
        "p50": durations.quantile(0.5) * unit,
        "p99": durations.quantile(0.99) * unit,
        "max": durations.max_s * unit,
    }


def _gc_totals() -> dict[str, int]:
    return {f"gen{i}": s["collections"] for i, s in enumerate(gc.get_stats())}


def run_flow_bench(
    boards: int = 2,
    seconds: float = 5.0,
    record: bool = True,
    host: str = "127.0.0.1",
    affinity: bool = True,
    probe: str | None = "sleep",
    probe_period_s: float = PERIOD_S,
    probe_on: str = "other",
    trace_handles: bool = False,
) -> dict[str, Any]:
    """Run the emulator with ``boards`` benches at 2 kHz and measure the flow path.

    ``affinity``: keep the host's loop on a core of its own, apart from the emulator and the
    writer, where there are 2 cores or more (``bench.affinity``).
    """
    if not 1 <= boards <= 16:
        raise DriverError(f"--boards must be in 1..16, got {boards}")
    if not 0 < seconds <= 600:
        raise DriverError(f"--seconds must be in (0, 600], got {seconds}")
    plan = plan_cpus(available_cpus()) if affinity else None
    if probe is not None:
        check_probe(probe, probe_period_s)
    if probe_on not in ("loop", "other"):
        raise DriverError(f"the probe goes on the 'loop' core or an 'other' one, got {probe_on!r}")
    if probe_on == "loop" and not affinity:
        raise DriverError(
            "probe_on='loop' needs affinity=True: unpinned, the loop has no core of its own for "
            "the probe to sit on"
        )
    return _run(boards, seconds, record, host, plan, probe, probe_period_s, probe_on, trace_handles)


def _run(
    boards: int,
    seconds: float,
    record: bool,
    host: str,
    plan: CpuPlan | None,
    probe_mode: str | None,
    probe_period_s: float = PERIOD_S,
    probe_on: str = "other",
    trace_handles: bool = False,
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as scratch:
        proc, endpoints = start_emulator(boards, 2000, host, scratch)
        probe: JitterProbe | None = None
        try:
            if probe_mode is not None:
                probe = JitterProbe(probe_mode, probe_period_s)
                if plan is not None:
                    # Beside the loop's core by default: on it, every wake-up is a chance for
                    # other work to take the core from the loop (measured: 1.5-3x the turns
                    # over 2 ms on a loaded machine).
                    pin_process(probe.pid, plan.host if probe_on == "loop" else plan.boards)
            if plan is not None:
                pin_process(proc.pid, plan.boards)
            boards_cpus = process_cpus(proc.pid)
            cpu_before = cpu_seconds(proc.pid)
            wall = time.perf_counter()
            rrd = Path(scratch) / "bench.rrd" if record else None
            with this_thread_on(plan.host) if plan is not None else contextlib.nullcontext():
                result = asyncio.run(
                    _measure(endpoints, seconds, rrd, plan, proc.pid, probe, trace_handles)
                )
            cpu_after = cpu_seconds(proc.pid)
            wall = time.perf_counter() - wall
        finally:
            try:
                if probe is not None:
                    probe.end()
            finally:
                proc.end()
    emulator_cpu = (
        100.0 * (cpu_after - cpu_before) / wall
        if cpu_before is not None and cpu_after is not None
        else None
    )
    return {
        "boards": boards,
        "rate_hz": 2000.0,
        "seconds": seconds,
        "recording": record,
        **result,
        "cpu_affinity": {
            "host": result["cpu_affinity"]["host"],
            "boards": boards_cpus,
            "writer": result["cpu_affinity"]["writer"],
        },
        "cpu_pinned": plan is not None,
        "emulator_cpu_percent": emulator_cpu,
    }
