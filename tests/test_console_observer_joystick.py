"""The observer panel's Joystick mode over the websocket, against the real bench emulator.

Joystick sends nothing itself: it checks the board may be jogged and returns the jog's
limits; the output desired position then moves only through ``jog`` messages (the deadman
lease, rate and range limited on the server). The audit log holds one entry per lease start
and end, not one per renewal.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from console.jog import JOG_PERIOD_S
from tests.console_harness import WsClient, running_console
from tests.test_console_jog import jog, operator, target, wait_still


def test_joystick_mode_moves_the_output_position_only_through_the_jog_lease(
    tmp_path: Path,
) -> None:
    log = tmp_path / "audit.log"
    with running_console(tmp_path / "flash", audit_path=log) as (server, _emu):
        viewer = WsClient(server)
        reply = viewer.request("observer_mode", board="Bench", mode="joystick")
        assert reply["error"]["code"] == "NOT_OPERATOR", reply
        client = operator(server)
        start = wait_still(client)
        mode = client.request("observer_mode", board="Bench", mode="joystick")
        assert mode["ok"], mode
        result = mode["result"]
        assert result["mode"] == "JOYSTICK"
        limits = result["limits"]
        assert limits["low"] < start < limits["high"] and limits["rate_counts_s"] > 0
        # The mode alone moves nothing.
        time.sleep(5 * JOG_PERIOD_S)
        assert target(client) == start
        t0 = time.monotonic()
        first = jog(client, 1, 1.0, 0.5)[0]["result"]
        assert first["active"] and first["limits"]["Bench"] == limits
        moving = target(client)
        elapsed = time.monotonic() - t0
        assert moving > start, "a positive stick raises the output desired position"
        assert moving - start <= limits["rate_counts_s"] * (elapsed + 2 * JOG_PERIOD_S)
        assert client.request("jog", lease=1, deadman=False)["ok"]
        held = wait_still(client, timeout=2.0)
        assert moving <= held <= moving + limits["rate_counts_s"] * 0.5
        # Another Mode takes over: the stopped lease never resumes.
        assert client.request("observer_mode", board="Bench", mode="hold")["ok"]
        again = client.request("jog", lease=1, deadman=True, axes={"Bench": 1.0})
        assert again["error"]["code"] == "JOG_ENDED", again
        # A second press jogs again; STOP ends it.
        jog(client, 2, -1.0, 0.2)
        assert viewer.request("stop")["ok"]
        # Not held any more: joystick mode is refused until MOVE.
        reply = client.request("observer_mode", board="Bench", mode="joystick")
        assert reply["error"]["code"] == "NOT_ARMED", reply
        viewer.close()
        client.close()
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    kinds = [(e["request"], e["outcome"]) for e in entries]
    # Renewals are coalesced: about 35 accepted jog messages, no line of their own.
    assert ("Jog", "accepted") not in kinds, kinds
    assert ("Jog", "refused") in kinds  # refusals are still each logged
    starts = [e for e in entries if e["request"] == "JogStart"]
    ends = [e for e in entries if e["request"] == "JogEnd"]
    assert [e["args"]["lease"] for e in starts] == [1, 2]
    assert [e["args"]["lease"] for e in ends] == [1, 2]
    assert starts[0]["session"] == client.session and starts[0]["client"].startswith("127.0.0.1:")
    assert starts[0]["args"]["boards"] == ["Bench"]
    assert starts[0]["args"]["limits"]["Bench"] == limits
    first_end, second_end = (e["args"] for e in ends)
    assert first_end["reason"] == "released"
    assert second_end["reason"] == "STOP ended the jog"
    assert first_end["renewals"] >= 10, first_end  # 0.5 s of renewals at 50 Hz
    assert 0 < first_end["moved_counts"]["Bench"] <= held - start
    assert second_end["moved_counts"]["Bench"] < 0
    assert 0.4 < first_end["seconds"] < 5.0
    # Each end follows its start, in order.
    order = [(e["request"], e["args"].get("lease")) for e in entries if "Jog" in e["request"]]
    order = [o for o in order if o[0] != "Jog"]
    assert order == [("JogStart", 1), ("JogEnd", 1), ("JogStart", 2), ("JogEnd", 2)]
