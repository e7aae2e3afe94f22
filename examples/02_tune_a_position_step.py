"""Tune the board's position loop: the same step with two P gains, figures read out.

    python examples/02_tune_a_position_step.py

Arms an emulated bench in POSITION mode, steps the rotor setpoint by 1 rad and measures
rise time, overshoot and settling of the rotor from the telemetry stream.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from backend.tuning import StepMetrics, step_metrics
from drivers.client import BoardClient, BoardNetwork, TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, InputMode
from sim.server import EmulatorServer

STEP_COUNTS = COUNTS_PER_RAD  # 1 rad of rotor
RECORD_S = 1.0


async def step_response(board: BoardClient, p_gain: int) -> StepMetrics:
    config = await board.request_config()
    # A 250 ms watchdog: this script is not real-time, and a busy machine stalls it.
    tuned = replace(config, pos_p_gain=p_gain, pos_d_gain=p_gain // 50, watchdog_ms=250)
    await board.write_config(tuned)
    await board.move()
    await asyncio.sleep(0.3)  # settle where we are
    start = board.latest.telemetry.position  # type: ignore[union-attr]
    frames: list[TelemetryFrame] = []
    unsubscribe = board.subscribe(frames.append)
    for _ in range(int(RECORD_S * 100)):
        board.command(InputMode.POSITION, position=start + STEP_COUNTS)
        await asyncio.sleep(0.01)
    unsubscribe()
    if frames[-1].telemetry.faults:
        raise SystemExit(f"the board faulted: {frames[-1].telemetry.fault_set!r}")
    await board.stop()
    await board.clear_faults()
    t0 = frames[0].board_time_us
    return step_metrics(
        [(f.board_time_us - t0) * 1e-6 for f in frames],
        [f.telemetry.position for f in frames],
        start=start,
        target=start + STEP_COUNTS,
    )


async def run(host: str, port: int) -> None:
    network = await BoardNetwork.open("127.0.0.1")
    try:
        board = network.board(host, port)
        board.start()
        await board.next_frame()
        for gain in (50_000, 150_000):
            m = await step_response(board, gain)
            print(
                f"P {gain:>7}: rise {m.rise_time_s * 1e3:6.1f} ms, overshoot "
                f"{m.overshoot_pct:5.1f} %, settling {m.settling_time_s * 1e3:6.1f} ms, "
                f"error {m.steady_state_error / COUNTS_PER_RAD * 1e3:+.2f} mrad"
            )
    finally:
        await network.close()


def main() -> int:
    with (
        tempfile.TemporaryDirectory() as flash,
        EmulatorServer("bench", port=0, flash_dir=Path(flash)) as server,
    ):
        _, host, port = server.endpoints[0]
        asyncio.run(run(host, port))
    return 0


if __name__ == "__main__":
    sys.exit(main())
