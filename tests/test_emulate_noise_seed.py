"""`jimi emulate --noise-seed N`: the boards read the noise of `Emulator(noise_seed=N)`."""

from __future__ import annotations

from pathlib import Path

import pytest

from console.cli import build_parser, emulator_server
from console.cli import main as jimi
from sim.emulator import Emulator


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


def test_emulate_draws_its_sensor_noise_from_the_given_seed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seeded = _served(tmp_path, "--noise-seed", "7")
    assert seeded == _sensed_currents(Emulator(noise_seed=7))
    assert _served(tmp_path, "--noise-seed", "8") != seeded
    # Without the option every run reads the emulator's default noise.
    assert _served(tmp_path) == _sensed_currents(Emulator())
    assert jimi(["emulate", "--port", "0", "--flash-dir", str(tmp_path), "--noise-seed", "-1"]) == 2
    assert "noise_seed must be an integer >= 0, got -1" in capsys.readouterr().err
