"""``jimi record`` and ``jimi identify``: record boards to .rrd, identify from a recording."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from backend.observer import HypoSeaObserver, ObserverParams, power_terms
from backend.observer.identify import identify_run
from console.recorder import Recorder, RecordingError, read_recording
from drivers.client import BoardClient, BoardNetwork, ClientOptions
from drivers.discovery import discover
from drivers.messages import InputMode, Telemetry

EXCITATIONS = ("none", "sine", "chirp")
#: Excitation: amplitude on the rotor [counts] (0.2 rad of rotor is ~0.7 deg of link).
EXCITE_AMPLITUDE = 200_000
CHIRP_HZ = (0.3, 3.0)
COMMAND_HZ = 200.0


#: Watchdog while exciting: a recording host is no real-time program, and a board that
#: disarms mid-run leaves a recording without excitation.
EXCITE_WATCHDOG_MS = 250


async def _excite_sine(client: BoardClient) -> None:
    config = await client.request_config()
    await client.write_config(
        replace(
            config,
            input_mode=InputMode.SINE_BOUNCE,
            sine_amplitude=EXCITE_AMPLITUDE,
            watchdog_ms=max(config.watchdog_ms, EXCITE_WATCHDOG_MS),
        )
    )
    await client.move()


async def _excite_chirp(clients: Sequence[BoardClient], seconds: float) -> None:
    centres = {}
    for client in clients:
        config = await client.request_config()
        await client.write_config(
            replace(config, watchdog_ms=max(config.watchdog_ms, EXCITE_WATCHDOG_MS))
        )
        await client.move()
        frame = client.latest or await client.next_frame()
        centres[client.name] = frame.telemetry.position
    f0, f1 = CHIRP_HZ
    steps = int(seconds * COMMAND_HZ)
    for k in range(steps):
        t = k / COMMAND_HZ
        # Linear chirp: the phase is the integral of a frequency rising from f0 to f1.
        phase = 2 * math.pi * (f0 * t + (f1 - f0) * t * t / (2 * seconds))
        for client in clients:
            target = centres[client.name] + round(EXCITE_AMPLITUDE * math.sin(phase))
            client.command(InputMode.POSITION, position=target)
        await asyncio.sleep(1 / COMMAND_HZ)


async def record(
    endpoints: Sequence[tuple[str, int]], seconds: float, excite: str, out: Path
) -> dict[str, Any]:
    """Record every telemetry frame of the boards for ``seconds``; excite them if asked.

    An excited run ends with STOP (the boards latch Emerg. Stop: clear it to run again).
    """
    if excite not in EXCITATIONS:
        raise RecordingError(f"--excite must be one of {EXCITATIONS}, got {excite!r}")
    if not 0 < seconds <= 3600:
        raise RecordingError(f"--seconds must be in (0, 3600], got {seconds}")
    network = await BoardNetwork.open("127.0.0.1" if _loopback(endpoints) else "0.0.0.0")
    try:
        found = await discover(network, list(endpoints))
        missing = {f"{h}:{p}" for h, p in endpoints} - {f"{b.host}:{b.port}" for b in found}
        if missing:
            raise RecordingError(f"no answer from {sorted(missing)}")
        clients = [network.board(b.host, b.port, options=ClientOptions()) for b in found]
        with Recorder(out) as recorder:
            for client in clients:
                client.start()
                client.subscribe(recorder.add_frame)
            before = {c.name: c.counters() for c in clients}
            try:
                if excite == "sine":
                    for client in clients:
                        await _excite_sine(client)
                    await asyncio.sleep(seconds)
                elif excite == "chirp":
                    await _excite_chirp(clients, seconds)
                else:
                    await asyncio.sleep(seconds)
                # What the boards were doing at the end: an excitation cut short shows here.
                ended = {c.name: c.latest.telemetry if c.latest else None for c in clients}
            finally:
                if excite != "none":
                    for client in clients:
                        await client.stop()
        boards = {}
        for client in clients:
            now, was = client.counters(), before[client.name]
            last = ended[client.name]
            boards[client.name] = {
                "frames": now.frames - was.frames,
                "lost_frames": now.lost - was.lost,
                "malformed": now.malformed - was.malformed,
                "armed_at_end": bool(last and last.armed),
                "faults_at_end": [f.name for f in last.fault_set if f.name] if last else [],
            }
        return {"path": str(out), "seconds": seconds, "excite": excite, "boards": boards}
    finally:
        await network.close()


def _loopback(endpoints: Sequence[tuple[str, int]]) -> bool:
    return all(host.startswith("127.") or host == "localhost" for host, _ in endpoints)


def _mean_abs_total(frames: Sequence[Telemetry], dt: float, params: ObserverParams) -> float:
    observer = HypoSeaObserver(params)
    totals = []
    for frame in frames:
        estimate = observer.update(frame, dt)
        if estimate.time_s >= 0.5:
            totals.append(abs(power_terms(estimate, params).total))
    return float(np.mean(totals)) if totals else math.nan


def identify_recording(
    path: Path, *, board: str | None = None, params: ObserverParams | None = None
) -> dict[str, Any]:
    """Identify the observer parameters of one board from a recording.

    Keys: ``board``, ``samples``, ``parameters: {NAME: {value, ci95}}`` (ObserverParams
    names; ``m_l*l_l`` for the link's mass moment), ``residual_before_w`` and
    ``residual_after_w`` (mean |Total error| of the power balance with the starting belief
    and with the identified one).
    """
    series = read_recording(path)
    boards = sorted(b for b, kind in series if kind == "telemetry")
    if not boards:
        raise RecordingError(f"{path} holds no telemetry")
    if board is None:
        if len(boards) > 1:
            raise RecordingError(f"{path} holds boards {boards}: name one with --board")
        board = boards[0]
    if board not in boards:
        raise RecordingError(f"{path} has no board {board!r}; it has {boards}")
    recorded = series[(board, "telemetry")]
    frames = [f.telemetry for f in recorded.frames()]
    if len(frames) < 1000:
        raise RecordingError(f"{board}: {len(frames)} frames are too few to identify from")
    steps = np.diff(recorded.board_time_us)
    dt = float(np.median(steps)) * 1e-6
    belief = params or ObserverParams()
    result = identify_run(frames, dt, belief)
    return {
        "board": board,
        "samples": result.samples,
        "dt_s": dt,
        "parameters": {
            p.name: {"value": p.value, "ci95": list(p.interval)} for p in result.parameters
        },
        "residual_before_w": _mean_abs_total(frames, dt, belief),
        "residual_after_w": _mean_abs_total(frames, dt, result.params),
    }
