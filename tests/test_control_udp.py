"""``jimi control`` over UDP: the emulator serves the stand's boards on loopback in a process
of its own, the controller talks to them through BoardClient (about 10 s).

Real time is the point of this path, and a starved machine cannot give it: when the loop's
ticks fall far apart in the boards' own time the tracking figure means nothing and is
reported as a skip with what was measured; the path itself (arming, commands applied,
telemetry back, a complete report) is checked always.
"""

from __future__ import annotations

import json

import pytest

from console.cli import main

#: The figure is asserted when the loop ticked at least every 8 ms of board time on average
#: and no command waited more than 5 ticks: headless runs held the line within about 1 mm at
#: either (a tick every 8 ms, or 5 ticks of delay at 1 ms), so slower means a starved machine.
MAX_TICK_MS = 8.0
MAX_COMMAND_LAG = 5


def test_jimi_control_over_udp_tracks_the_line(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["control", "--scenario", "stand", "--controller", "computed_torque"]
    assert main([*argv, "--task", "line", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["transport"] == "udp"
    assert result["faults"] == {"Hip": 0, "Knee": 0}
    assert result["ticks"] > 100
    assert result["samples"] > 0
    lag = result["command_lag_ticks"]
    assert lag["max"] < 50  # commands reach the boards and are applied
    assert {"rms_error_mm", "peak_error_mm"} <= result.keys()
    per_tick_ms = result["seconds"] * 1000.0 / result["ticks"]
    if per_tick_ms > MAX_TICK_MS or lag["p99"] > MAX_COMMAND_LAG:
        pytest.skip(
            f"not real time on this machine: a tick every {per_tick_ms:.1f} ms of board time, "
            f"command lag p99 {lag['p99']} ticks; peak error {result['peak_error_mm']:.1f} mm"
        )
    assert result["peak_error_mm"] < 5.0
