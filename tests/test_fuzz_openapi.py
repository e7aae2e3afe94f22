"""schemathesis against the console's OpenAPI (``/openapi.json``), on a live console with the
emulator: generated requests for every operation, valid and not. No request may get a 5xx,
and none may change a board (the HTTP API only reads, and checks configs without sending).

``JIMI_FUZZ_EXAMPLES`` sets the examples per operation (default 30).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings

from tests.console_harness import TOKEN, running_console

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the test extra")

EXAMPLES = int(os.environ.get("JIMI_FUZZ_EXAMPLES", "30"))


def test_every_operation_survives_generated_requests(tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, emu):
        fw = emu.firmware("Bench")
        before = (fw.config, fw.armed, fw.faults, fw.counters().commands_applied)
        schema = schemathesis.openapi.from_url(f"{server.base_url}/openapi.json?token={TOKEN}")
        operations = [result.ok() for result in schema.get_all_operations()]
        assert {"/api/boards", "/api/config/check"} <= {op.path for op in operations}
        statuses: dict[str, set[int]] = {}
        for operation in operations:

            @settings(
                max_examples=EXAMPLES,
                deadline=None,
                database=None,
                suppress_health_check=list(HealthCheck),
            )
            @given(operation.as_strategy())
            def call(case: Any) -> None:
                case.query = {**(case.query or {}), "token": TOKEN}
                response = case.call(base_url=server.base_url, timeout=10)
                key = f"{case.method} {case.path}"
                statuses.setdefault(key, set()).add(response.status_code)
                assert response.status_code < 500, (key, case.query, case.body, response.text[:300])

            call()
        assert len(statuses) == len(operations)
        # Nothing an HTTP request did reached the board.
        assert (fw.config, fw.armed, fw.faults, fw.counters().commands_applied) == before
