"""`jimi emulate --noise-seed N`: the boards read the noise of `Emulator(noise_seed=N)`."""

from __future__ import annotations

from pathlib import Path

import pytest

from console.cli import build_parser, emulator_server
from sim.emulator import Emulator
from sim.errors import SimError


def _sensed_currents(emulator: Emulator, steps: int = 200) -> list[int]:
    """The raw current the idle board reads: its sensor's noise alone."""
    out = []
    for _ in range(steps):
        emulator.step()
        out.append(emulator.firmwares[0].telemetry().real_current_ma)
    return out


def _served(tmp_path: Path, *extra: str) -> list[int]:
    args = build_parser().parse_args(
        ["emulate", "--port", "0", "--flash-dir", str(tmp_path), *extra]
    )
    server = emulator_server(args)
    try:  # its emulator is stepped here, without starting the loop thread
        return _sensed_currents(server.emulator)
    finally:
        server.stop()


def test_emulate_draws_its_sensor_noise_from_the_given_seed(tmp_path: Path) -> None:
    seeded = _served(tmp_path, "--noise-seed", "7")
    assert seeded == _sensed_currents(Emulator(noise_seed=7))
    assert _served(tmp_path, "--noise-seed", "8") != seeded
    # Without the option every run reads the emulator's default noise.
    assert _served(tmp_path) == _sensed_currents(Emulator())


def test_emulate_refuses_a_negative_noise_seed_before_serving(tmp_path: Path) -> None:
    # The server `jimi emulate` would serve is refused at construction (built, never run:
    # were the check lost, this fails instead of serving forever).
    args = build_parser().parse_args(
        ["emulate", "--port", "0", "--flash-dir", str(tmp_path), "--noise-seed", "-1"]
    )
    with pytest.raises(SimError, match=r"noise_seed must be an integer >= 0, got -1"):
        emulator_server(args).stop()
