"""60 s of two bench boards at 2 kHz through the real driver and recorder: every frame kept,
and the replay through the same flows gives the live observer outputs exactly.

The boards are ``jimi emulate --count 2`` in their own process (as an operator runs them);
the host side is this test: driver, dataflow graph (observer and power balance per board),
recorder. Costs about 65 s (the recording runs in real time).

The live outputs are kept as packed bytes, not as the 240 000 pairs of dataclasses: a heap
growing by that many objects made the collector's full passes take 0.3-0.9 s each in the
loop that reads the boards (a loaded machine then overflowed the socket and lost frames the
recorder never saw); bytes are not tracked by the collector, and comparing them is bitwise.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
import subprocess
import sys
from dataclasses import fields, replace
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backend.dataflow import Graph, Source
from backend.observer import Estimate, HypoSeaObserver, ObserverParams, PowerTerms, power_terms
from console.recorder import Recorder, read_recording
from drivers.client import BoardNetwork, TelemetryFrame
from drivers.errors import BoardTimeout
from drivers.messages import InputMode

SECONDS = 60.0
DT_S = 5e-4

#: Live or replayed outputs by sequence number: an estimate and its power terms, packed.
Outputs = dict[int, bytes]


def _packer(cls: type[Estimate] | type[PowerTerms]) -> tuple[struct.Struct, attrgetter[Any]]:
    """Every field of ``cls`` in one C call, and their bit patterns as float64s."""
    names = [f.name for f in fields(cls)]
    # A bool packs exactly as 0.0 or 1.0 (and True == 1.0, as the dataclass compared).
    assert {f.type for f in fields(cls)} <= {"bool", "float"}, cls
    return struct.Struct(f"<{len(names)}d"), attrgetter(*names)


_ESTIMATE, _ESTIMATE_VALUES = _packer(Estimate)
_TERMS, _TERMS_VALUES = _packer(PowerTerms)


def _packed(estimate: Estimate, terms: PowerTerms) -> bytes:
    """An estimate and its terms as bytes: equal only when every value is bitwise equal
    (stricter than ``==`` on the dataclasses but for NaN, which ``_finite`` rules out)."""
    return _ESTIMATE.pack(*_ESTIMATE_VALUES(estimate)) + _TERMS.pack(*_TERMS_VALUES(terms))


def _observer_flows(graph: Graph, name: str, out: Outputs) -> Source[Any]:
    """The board's source, observer and power flows (inline); outputs by sequence number."""
    source = graph.source(f"{name}.telemetry")
    observer = HypoSeaObserver(ObserverParams())
    estimate = graph.flow(
        lambda frame: observer.update(frame.telemetry, DT_S), inputs=[source], name=f"{name}.est"
    )
    power = graph.flow(
        lambda e: power_terms(e, observer.params), inputs=[estimate], name=f"{name}.power"
    )
    graph.subscribe(
        power, lambda terms: out.__setitem__(source.value.seq, _packed(estimate.value, terms))
    )
    return source


async def _record_live(
    endpoints: list[tuple[str, str, int]], path: Path
) -> tuple[dict[str, Outputs], dict[str, tuple[int, int]]]:
    live: dict[str, Outputs] = {name: {} for name, _, _ in endpoints}
    network = await BoardNetwork.open("127.0.0.1")
    try:
        async with Graph() as graph:
            clients = [network.board(host, port, name=name) for name, host, port in endpoints]
            for client in clients:
                client.start()
                config = await client.request_config()
                await client.write_config(
                    replace(config, bcast_period=1, input_mode=InputMode.SINE_BOUNCE)
                )
                await client.move()
            with Recorder(path) as recorder:
                before = {c.name: c.counters() for c in clients}
                for client in clients:
                    # Recorder and flows see the same frames from here on (no await between).
                    client.subscribe(recorder.add_frame)
                    client.subscribe(_observer_flows(graph, client.name, live[client.name]).push)
                await asyncio.sleep(SECONDS)
                counts = {
                    c.name: (
                        c.counters().frames - before[c.name].frames,
                        c.counters().lost - before[c.name].lost,
                    )
                    for c in clients
                }
            faulted = [f.name for f in graph.stats().flows if f.faulted]
            for client in clients:
                # Cleanup only (the emulator is terminated next): a busy machine's emulator
                # may answer later than the driver's retries.
                with contextlib.suppress(BoardTimeout):
                    await client.stop()
    finally:
        await network.close()
    assert faulted == []
    return live, counts


def _finite(outputs: Outputs) -> bool:
    """No NaN or infinity among the values (a NaN would have failed the dataclasses' ``==``)."""
    return bool(np.isfinite(np.frombuffer(b"".join(outputs.values()), "<f8")).all())


def _replay(frames: list[TelemetryFrame], name: str) -> Outputs:
    """The recorded frames through the same flows, pushed one by one."""

    async def run() -> Outputs:
        out: Outputs = {}
        async with Graph() as graph:
            source = _observer_flows(graph, name, out)
            for frame in frames:
                source.push(frame)
                await asyncio.sleep(0)
        return out

    return asyncio.run(run())


@pytest.mark.timeout(200)
def test_a_minute_of_two_boards_loses_no_frame_and_replays_identically(tmp_path: Path) -> None:
    emulate = [
        sys.executable, "-m", "console.cli", "emulate", "--scenario", "bench", "--count", "2",
        "--host", "127.0.0.1", "--port", "0", "--flash-dir", str(tmp_path),
    ]  # fmt: skip
    proc = subprocess.Popen(emulate, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        announced = [json.loads(proc.stdout.readline()) for _ in range(2)]
        endpoints = [(a["board"], a["host"], int(a["port"])) for a in announced]
        path = tmp_path / "minute.rrd"
        live, counts = asyncio.run(_record_live(endpoints, path))
    finally:
        proc.terminate()
        proc.wait(10)
    series = read_recording(path)
    for name, outputs in live.items():
        frames = series[(name, "telemetry")].frames()
        received, lost = counts[name]
        # Every frame the driver received while recording is in the file, none lost on the
        # wire: consecutive sequence numbers from the first to the last.
        assert lost == 0, (name, counts)
        assert len(frames) == received, (name, len(frames), received)
        seqs = [f.seq for f in frames]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), name
        # 2 kHz for 60 s is 120 000 frames; a busy machine's emulator sends fewer.
        assert len(frames) > 60_000, (name, len(frames))
        replayed = _replay(frames, name)
        assert list(replayed) == seqs
        assert _finite(outputs), name
        for seq in seqs:
            assert replayed[seq] == outputs[seq], (name, seq)  # bitwise: packed bytes
