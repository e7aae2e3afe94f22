"""``jimi soak`` for ~20 s through the real command line: the console in its own process, the
emulator behind the lossy link, two scripted operators on the websocket.

The timing figures (false trips, trips later than timeout + one period) depend on how busy
the machine is and belong to the 10-minute run's report; this checks the contract and what
does not depend on timing: no stale command ever applied, every released or blacked-out
board disarmed itself, and the report's keys and units.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

LINK = "loss=5%,delay=20ms±10ms,dup=1%,reorder=1%"


def test_short_soak_reports_its_figures() -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "console.cli",
            "soak",
            "--minutes",
            "0.33",
            "--link",
            LINK,
            "--json",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=110,
        check=False,
    )
    assert run.returncode in (0, 1), run.stderr[-2000:]
    report = json.loads(run.stdout)
    assert report["link"].startswith("loss=5.0%,delay=20ms±10ms,dup=1.0%,reorder=1.0%")
    assert report["minutes"] >= 0.33
    assert report["cycles"] >= 1
    # Each cycle blacks out the link once and hands over once: both must disarm the board
    # (a cause that found the board already tripped, a false trip, expects nothing more).
    assert report["expected_trips"] + report["trips_while_held"] >= report["cycles"]
    # Every trip while held has its cause, from the link's trace and the emulator's stalls.
    causes = [trip["cause"] for trip in report["trip_log"]]
    assert len(causes) == min(report["trips_while_held"], 50)
    assert set(causes) <= {"link", "host", "starved"}
    counted = report["false_trips"] + report["host_late_trips"] + report["starved_trips"]
    assert counted == report["trips_while_held"] >= report["trips_with_emulator_overrun"]
    for trip in report["trip_log"]:
        assert trip["board_gap_ms"] > report["watchdog_ms"], trip
    # Ten heartbeats per timeout: the link alone cannot plausibly trip the board.
    assert report["heartbeat_period_ms"] == report["watchdog_ms"] / 10
    assert report["link_trip_bound"] < 1e-4
    assert report["late_trips"] >= report["late_trips_in_emulator_stall"]
    assert report["expected_trips"] >= 2
    assert not [m for m in report["missed"] if "no trip" in m], report["missed"]
    assert report["stale_commands_applied"] == 0
    assert report["firmware"]["commands_applied"] > 0
    # The link did its worst in both directions, and the script's requests got answers.
    for way in ("to_board", "to_host"):
        counters = report["link_counters"][way]
        assert counters["dropped"] > 0 and counters["duplicated"] > 0 and counters["reordered"] > 0
    # The script lets its STOP's last copies cross the link before it clears and moves again
    # (a copy after the clear latched Emergency Stop and the MOVE was refused).
    assert report["refused_count"] == 0, report["refused"]
    # A request is unanswered only when no try of it was answered in time (about 1e-4 of
    # them at 5 % loss: one in some 200 runs of this length), and the console counted each
    # as a timeout.
    asked = report["board_requests"]
    assert asked["requests"] > 0
    assert report["unanswered_count"] <= asked["timeouts"] <= 1, report["unanswered"]
    assert 0 < report["unanswered_expected"] < 0.1
    for key in ("rss_mb", "fds"):
        assert set(report[key]) == {"start", "end", "max", "growth"}
        assert report[key]["start"] > 0
    for key in ("ws_reply", "stop_to_disarmed"):
        assert 0 < report["latency_ms"][key]["p50"] <= report["latency_ms"][key]["p99"]
    healthy = not (
        report["false_trips"] or report["missed_trips"] or report["stale_commands_applied"]
    )
    assert run.returncode == (0 if healthy else 1)
