"""The audit log: every acting request with its session, client and outcome, one JSON line."""

from __future__ import annotations

import json
from pathlib import Path

from tests.console_harness import WsClient, running_console


def test_every_acting_request_is_logged_with_who_and_outcome(tmp_path: Path) -> None:
    log = tmp_path / "audit.log"
    with running_console(tmp_path / "flash", audit_path=log) as (server, _):
        viewer = WsClient(server)
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"]
            assert op.request("move", board="Bench")["ok"]
            assert not viewer.request("move", board="Bench")["ok"]  # refused: not the operator
            assert viewer.request("stop", board="Bench")["ok"]  # STOP is everyone's
            assert op.request("request_config", board="Bench")["ok"]  # a read: not logged
        finally:
            viewer.close()
            op.close()
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    summary = [(e["session"], e["request"], e["outcome"]) for e in entries]
    assert summary == [
        (op.session, "TakeControl", "accepted"),
        (op.session, "Move", "accepted"),
        (viewer.session, "Move", "refused"),
        (viewer.session, "Stop", "accepted"),
    ]
    refused = entries[2]
    assert refused["code"] == "NOT_OPERATOR" and refused["reason"]
    assert refused["args"] == {"board": "Bench"}
    assert all(e["client"].startswith("127.0.0.1:") and e["t"].endswith("Z") for e in entries)
