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

#: The figure is asserted when a command acted within 12 ms of board time (its tick plus the
#: ticks it waited, 99th percentile) and no two ticks were more than 50 ms apart: headless
#: runs held the line within 2 mm at 12 ms (2 ticks of wait at a 4 ms tick) and diverged at
#: 20 ms, and within 2.4 mm across one 50 ms stall (9.7 mm across 100 ms).
MAX_COMMAND_DELAY_MS = 12.0
MAX_TICK_GAP_MS = 50.0


def test_jimi_control_over_udp_tracks_the_line(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["control", "--scenario", "stand", "--controller", "computed_torque"]
    code = main([*argv, "--task", "line", "--json"])
    result = json.loads(capsys.readouterr().out)  # a report always, even of a partial run
    assert result["transport"] == "udp"
    assert {"rms_error_mm", "peak_error_mm", "faults", "completed"} <= result.keys()
    assert result["samples"] > 0
    delay_ms, gap_ms = result["command_delay_ms_p99"], result["tick_interval_ms_max"]
    if delay_ms > MAX_COMMAND_DELAY_MS or gap_ms > MAX_TICK_GAP_MS:
        # Late commands on a starved machine can drive the leg into Overcurrent: the run then
        # ends at once, reports what it measured and exits 1.
        pytest.skip(
            f"not real time on this machine: commands acted after {delay_ms:.1f} ms, ticks "
            f"up to {gap_ms:.0f} ms apart (every {result['tick_interval_ms']:.1f} ms of board "
            f"time on average); peak error {result['peak_error_mm']:.1f} mm; completed "
            f"{result['completed']}, faults {result['faults']}"
        )
    # On a real-time run no board faults, the run completes, and commands act at once.
    assert result["faults"] == {"Hip": 0, "Knee": 0}
    assert result["completed"] and code == 0
    assert result["ticks"] > 100
    lag = result["command_lag_ticks"]
    assert lag["p50"] < 5 and lag["max"] < 50
    assert result["peak_error_mm"] < 5.0
