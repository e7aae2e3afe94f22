"""``jimi bench wire``: telemetry throughput, loss and latency from emulated boards to the driver.

The emulator runs in its own process (as it would on the lab network: a board is another
machine), the driver in this one. Latency is the board's header timestamp to the driver's
arrival time; both read the same monotonic clock because the emulator's board clock is the
host's monotonic clock.
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
import time
from dataclasses import replace
from typing import Any

from backend.child_process import ChildProcess, json_record
from drivers.client import BoardClient, BoardNetwork, TelemetryFrame
from drivers.counters import LatencyStats
from drivers.errors import DriverError

#: The emulator's board clock ticks in half-milliseconds.
HALF_MS_PER_S = 2000
WARMUP_S = 0.5
#: How long the emulator may take to announce its boards (MuJoCo's import included) [s].
START_TIMEOUT_S = 60.0


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process from /proc (None where there is no /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(parts[11]) + int(parts[12])) / ticks


def _board_record(line: str) -> dict[str, Any] | None:
    """A board's announcement by ``jimi emulate`` (None for any other line)."""
    return json_record(line, "board")


def emulator_records(
    boards: int, host: str, flash_dir: str, physics_hz: int | None = None
) -> tuple[ChildProcess, list[dict[str, Any]]]:
    """``jimi emulate`` with ``boards`` benches on ephemeral ports, in its own process; the
    boards' announced records (``ChildProcessStartError`` with its stderr if it fails)."""
    cmd = [
        sys.executable, "-m", "console.cli", "emulate", "--scenario", "bench",
        "--count", str(boards), "--host", host, "--port", "0", "--flash-dir", flash_dir,
    ]  # fmt: skip
    if physics_hz is not None:
        cmd += ["--physics-hz", str(physics_hz)]
    child = ChildProcess(cmd, name="the emulator")
    try:
        return child, [child.ready(_board_record, START_TIMEOUT_S) for _ in range(boards)]
    except BaseException:
        child.end()
        raise


def start_emulator(
    boards: int, physics_hz: int, host: str, flash_dir: str
) -> tuple[ChildProcess, list[tuple[str, str, int]]]:
    """As ``emulator_records``; the boards as (name, host, port)."""
    child, records = emulator_records(boards, host, flash_dir, physics_hz)
    return child, [(r["board"], r["host"], int(r["port"])) for r in records]


async def _measure(
    endpoints: list[tuple[str, str, int]], period_half_ms: int, seconds: float, host: str
) -> dict[str, Any]:
    network = await BoardNetwork.open(host)
    clients: list[BoardClient] = []
    try:
        for name, board_host, port in endpoints:
            client = network.board(board_host, port, name=name)
            client.start()
            clients.append(client)
        for client in clients:
            config = await client.request_config()
            await client.write_config(replace(config, enable_bcast=1, bcast_period=period_half_ms))
        await asyncio.sleep(WARMUP_S)
        latencies: list[int] = []

        def collect(frame: TelemetryFrame) -> None:
            latencies.append(frame.host_time_us - frame.board_time_us)

        before = [c.counters() for c in clients]
        cpu0, wall0 = time.process_time(), time.perf_counter()
        unsubscribes = [c.subscribe(collect) for c in clients]
        await asyncio.sleep(seconds)
        for unsubscribe in unsubscribes:
            unsubscribe()
        cpu1, wall1 = time.process_time(), time.perf_counter()
        after = [c.counters() for c in clients]
    finally:
        await network.close()
    elapsed = wall1 - wall0
    frames = sum(a.frames - b.frames for a, b in zip(after, before, strict=True))
    stats = LatencyStats.of([float(x) for x in latencies])
    return {
        "received_hz": frames / elapsed,
        "lost_frames": sum(a.lost - b.lost for a, b in zip(after, before, strict=True)),
        "malformed": sum(a.malformed - b.malformed for a, b in zip(after, before, strict=True)),
        "duplicates": sum(a.duplicates - b.duplicates for a, b in zip(after, before, strict=True)),
        "reordered": sum(a.reordered - b.reordered for a, b in zip(after, before, strict=True)),
        "stream_drops": sum(a.stream_drops for a in after),
        "latency_us": {"p50": stats.p50, "p99": stats.p99, "max": stats.max},
        "cpu_percent": 100.0 * (cpu1 - cpu0) / elapsed,
        "elapsed_s": elapsed,
    }


def run_wire_bench(
    boards: int, rate_hz: float, seconds: float, host: str = "127.0.0.1"
) -> dict[str, Any]:
    """Run the emulator with ``boards`` benches broadcasting at ``rate_hz`` and measure."""
    if not 1 <= boards <= 64:
        raise DriverError(f"--boards must be in 1..64, got {boards}")
    if not 0 < seconds <= 600:
        raise DriverError(f"--seconds must be in (0, 600], got {seconds}")
    if not host.startswith("127."):
        raise DriverError(f"the wire bench only runs on loopback, got {host}")
    period = round(HALF_MS_PER_S / rate_hz) if rate_hz > 0 else 0
    if not 1 <= period <= 2000 or abs(HALF_MS_PER_S / period - rate_hz) > 1e-6 * rate_hz:
        raise DriverError(
            f"--rate must be 2000 Hz divided by a whole number of half-ms (1..2000), got {rate_hz}"
        )
    # The physics must tick at least as fast as the telemetry; 1 kHz suffices below 2 kHz.
    physics_hz = 2000 if period == 1 else 1000
    with tempfile.TemporaryDirectory() as flash_dir:
        proc, endpoints = start_emulator(boards, physics_hz, host, flash_dir)
        try:
            cpu_before = cpu_seconds(proc.pid)
            wall_before = time.perf_counter()
            result = asyncio.run(_measure(endpoints, period, seconds, host))
            cpu_after = cpu_seconds(proc.pid)
            wall = time.perf_counter() - wall_before
        finally:
            proc.end()
    emulator_cpu = (
        100.0 * (cpu_after - cpu_before) / wall
        if cpu_before is not None and cpu_after is not None
        else None
    )
    return {
        "boards": boards,
        "rate_hz": HALF_MS_PER_S / period,
        "seconds": seconds,
        "physics_hz": physics_hz,
        "expected_hz": boards * HALF_MS_PER_S / period,
        **result,
        "emulator_cpu_percent": emulator_cpu,
    }
