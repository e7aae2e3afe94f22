"""The identification chirp's rotor target (``console.recording.chirp_target``), on its own.

Pure arithmetic: 20 s of targets at the chirp's 1 kHz command rate (well under a second)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.hyposea import HypoSeaParams
from console.recorder import RecordingError
from console.recording import COMMAND_HZ, chirp_target, record
from drivers.messages import COUNTS_PER_RAD, BoardConfig

SECONDS = 20.0
DT_S = 1.0 / COMMAND_HZ
#: The widest identification draw's K_T (+25 % of the default).
WIDEST_K_T = 1.25 * HypoSeaParams().k_t_nm_per_a


def _targets_rad(centre: int = 0) -> np.ndarray:
    """The targets from before the start to after the end, the centre outside the chirp [rad]."""
    n = round(SECONDS / DT_S)
    inside = [chirp_target(centre, k * DT_S, SECONDS) for k in range(n + 1)]
    return (np.array([centre, *inside, centre], dtype=np.float64) - centre) / COUNTS_PER_RAD


def test_the_chirp_starts_and_ends_at_the_centre_without_a_step_of_speed() -> None:
    assert chirp_target(123_456, 0.0, SECONDS) == 123_456
    assert chirp_target(123_456, SECONDS, SECONDS) == 123_456
    speed = np.diff(_targets_rad()) / DT_S
    # The target's acceleration is at most about 1.4e3 rad/s^2 (the 5 Hz sine's 1.2 rad
    # and the chirp's 0.6 rad at 3 Hz): 1.4 rad/s per command. An unfaded 3 Hz chirp would
    # start with a step of 11.3 rad/s.
    assert np.abs(np.diff(speed)).max() < 2.0
    assert abs(speed[0]) < 0.1 and abs(speed[-1]) < 0.1


def test_the_chirp_sweeps_down() -> None:
    x = _targets_rad()[1:-1]
    # A moving mean over one period of the 5 Hz rotor sine cancels it, leaving the chirp.
    period = round(1.0 / (5.0 * DT_S))
    chirp = np.convolve(x, np.ones(period) / period, mode="same")
    t = np.arange(x.size) * DT_S

    def crossings(start_s: float, end_s: float) -> int:
        part = chirp[(t >= start_s) & (t < end_s)]
        return int(np.count_nonzero(np.diff(np.sign(part)) != 0))

    early, late = crossings(2.0, 6.0), crossings(14.0, 18.0)
    assert early > 2 * late > 0  # about 2.5 Hz early, 0.75 Hz late


def test_the_chirps_back_emf_stays_under_the_supply_and_its_swing_within_the_limits() -> None:
    x = _targets_rad()
    peak_speed = float(np.abs(np.diff(x) / DT_S).max())
    # The sine's 37.7 rad/s and the chirp's 11.3 rad/s at 3 Hz, near each other's peak.
    assert 44.0 < peak_speed < 50.0
    assert peak_speed * WIDEST_K_T < HypoSeaParams().supply_v  # about 18 V of 25.6 V
    config = BoardConfig()
    counts = np.array([chirp_target(0, k * DT_S, SECONDS) for k in range(round(SECONDS / DT_S))])
    assert config.min_position < counts.min() and counts.max() < config.max_position


async def test_record_refuses_a_bcast_per_that_is_not_a_whole_number(tmp_path: Path) -> None:
    # Refused before any datagram is sent (nothing listens on port 9).
    for bad in (1.5, True):
        with pytest.raises(RecordingError, match="--bcast-per must be a whole number"):
            await record([("127.0.0.1", 9)], 1.0, "none", tmp_path / "x.rrd", bcast_per=bad)  # type: ignore[arg-type]
    assert not (tmp_path / "x.rrd").exists()
