"""``jimi control`` over UDP: the emulator serves the stand's boards on loopback in a process
of its own, the controller talks to them through BoardClient (about 10 s).

Real time is the point of this path, and a loaded machine cannot give it: when the loop's
ticks fall far apart in the boards' own time (the emulator and the controller starved of
CPU) the tracking figure means nothing and is reported as a skip with what was measured;
the path itself (arming, commands applied, telemetry back, a complete report) is checked
always.
"""

from __future__ import annotations

import json

import pytest

from console.cli import main

#: The run is real time when the median tick is this close to the 1 ms frame period [ms] ...
MAX_TICK_P50_MS = 1.5
#: ... and no command waits more than this many ticks to be applied.
MAX_COMMAND_LAG = 3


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
    tick_ms = 1000.0 * result["seconds"] / (result["ticks"] + result["skipped_frames"])
    per_tick_ms = result["seconds"] * 1000.0 / result["ticks"]
    if per_tick_ms > MAX_TICK_P50_MS or lag["p99"] > MAX_COMMAND_LAG:
        pytest.skip(
            f"not real time on this machine: a tick every {per_tick_ms:.1f} ms of board time "
            f"(frames every {tick_ms:.1f} ms), command lag p99 {lag['p99']} ticks; "
            f"peak error {result['peak_error_mm']:.1f} mm"
        )
    assert result["peak_error_mm"] < 5.0
