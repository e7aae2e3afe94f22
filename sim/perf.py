"""Measure what one emulated board costs per physics step: ``python -m sim.perf [counts...]``.

Every board is armed in SINE_BOUNCE (PID, limiter and physics all busy) with one telemetry
subscriber at the default 1 kHz broadcast. Two figures per board count:

- headless: steps as fast as possible on a simulated clock (the pure per-step cost);
- real time: the UDP server for a few seconds, subscribed over loopback, with its loop load
  (compute time per period), lateness and overruns.
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

from drivers.messages import (
    BoardConfig,
    ConfigWrite,
    Heartbeat,
    InputMode,
    MsgType,
    Packet,
    Request,
)
from drivers.protocol import encode
from sim.emulator import Emulator
from sim.server import EmulatorServer, LoopStats

_HOST = ("127.0.0.1", 9)
_CONFIG = replace(BoardConfig(), input_mode=InputMode.SINE_BOUNCE, watchdog_ms=10_000)


@dataclass(frozen=True, slots=True)
class HeadlessCost:
    """Per-step cost of a headless run."""

    count: int
    step_us: float
    """Wall time of one physics step with every board's tick."""

    @property
    def board_step_us(self) -> float:
        """Cost of one board for one step."""
        return self.step_us / self.count


def _setup_messages() -> list[bytes]:
    return [
        encode(Packet(0, 1, 0, ConfigWrite(1, _CONFIG))),
        encode(Packet(0, 2, 0, Request(MsgType.MOVE, 2))),
    ]


def headless_cost(
    count: int, seconds: float = 1.0, repeats: int = 3, physics_hz: float = 2000.0
) -> HeadlessCost:
    """Best of ``repeats`` runs of ``seconds`` simulated time, as fast as possible."""
    emulator = Emulator(count=count, physics_hz=physics_hz)
    for k in range(count):
        for data in _setup_messages():
            emulator.receive(k, data, _HOST)
    beat = encode(Packet(0, 3, 0, Heartbeat(hold=True)))
    chunk = 1000  # steps between heartbeats (0.5 s): the subscription stays alive
    best = float("inf")
    for _ in range(repeats):
        spent = 0.0
        for _ in range(max(1, round(seconds * 1e9 / emulator.dt_ns / chunk))):
            for k in range(count):
                emulator.receive(k, beat, _HOST)
            start = time.perf_counter()
            for _ in range(chunk):
                emulator.step()
            spent += time.perf_counter() - start
            for name in emulator.names:
                emulator.outbox(name)
        best = min(best, spent / (chunk * max(1, round(seconds * 1e9 / emulator.dt_ns / chunk))))
    return HeadlessCost(count, best * 1e6)


def realtime_stats(count: int, seconds: float = 3.0, physics_hz: float = 2000.0) -> LoopStats:
    """Run the UDP server for ``seconds`` with a subscribed, holding host per board."""
    with tempfile.TemporaryDirectory() as flash:
        server = EmulatorServer(port=0, count=count, flash_dir=Path(flash), physics_hz=physics_hz)
        host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host.bind(("127.0.0.1", 0))
        host.setblocking(False)
        try:
            with server:
                boards = [(h, p) for _, h, p in server.endpoints]
                for board in boards:
                    for data in _setup_messages():
                        host.sendto(data, board)
                beat = encode(Packet(0, 3, 0, Heartbeat(hold=True)))
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    for board in boards:
                        host.sendto(beat, board)
                    # Drain what arrived; the host's own cost should not count much.
                    try:
                        while host.recv(2048):
                            pass
                    except BlockingIOError:
                        pass
                    time.sleep(0.05)
                return server.stats()
        finally:
            host.close()


def main(argv: list[str]) -> int:
    """Print the figures for the given board counts (default 1 and 16)."""
    parser = argparse.ArgumentParser(prog="python -m sim.perf", description=__doc__)
    parser.add_argument("counts", nargs="*", type=int, default=[1, 16], help="board counts")
    parser.add_argument("--physics-hz", type=float, default=2000.0)
    args = parser.parse_args(argv)
    for count in args.counts:
        cost = headless_cost(count, physics_hz=args.physics_hz)
        stats = realtime_stats(count, physics_hz=args.physics_hz)
        print(
            f"{count:3d} boards: headless {cost.step_us:7.1f} us/step "
            f"({cost.board_step_us:5.1f} us/board-step); real time at "
            f"{1e6 / stats.dt_us:.0f} Hz: load {stats.load:6.1%}, step mean "
            f"{stats.step_mean_us:6.1f} max {stats.step_max_us:7.1f} us, late mean "
            f"{stats.late_mean_us:6.1f} max {stats.late_max_us:7.1f} us, "
            f"overruns {stats.overruns}, steps {stats.steps} in {stats.elapsed_s:.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
