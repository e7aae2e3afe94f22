"""``jimi bench console``: its JSON keys on a tiny run, and its refusals."""

from __future__ import annotations

import pytest

from bench.console import run_console_bench
from console.cli import BENCHES
from drivers.errors import DriverError
from tests.browser import needs_chromium


def test_refuses_bad_arguments() -> None:
    assert "console" in BENCHES
    with pytest.raises(DriverError, match="seconds must be in"):
        run_console_bench(seconds=0)
    with pytest.raises(DriverError, match="loopback"):
        run_console_bench(seconds=1, host="10.0.0.1")
    with pytest.raises(DriverError, match="browsers must be"):
        run_console_bench(seconds=1, browsers=0)


@needs_chromium
def test_tiny_run_has_the_contract_keys() -> None:
    # One browser keeps the run short; the CLI's default connects three.
    result = run_console_bench(seconds=0.5, fill_s=0.5, browsers=1)
    latency = result["e2e_latency_ms"]
    assert set(latency) == {"p50", "p99"} and 0 < latency["p50"] <= latency["p99"]
    assert result["scope_fps"] > 0 and result["frames_with_new_samples"] > 0
    assert result["channels"] == 32 and result["browsers"] == 1
    assert result["points_in_view"] > 0
    assert result["server_cpu_percent"] is not None and result["server_cpu_percent"] > 0
    # The latency's stages, each measured (a latency channel of each board was drawn).
    stages = result["e2e_stages_ms"]
    assert set(stages) == {"board_to_console", "board_to_browser", "browser_to_drawn"}
    assert all(0 < s["p50"] <= s["p99"] for s in stages.values()), stages
    page = result["page_stage_ms_per_frame"]
    assert set(page) == {"receive", "trigger", "range", "grid", "traces", "cursors", "readouts"}
    assert page["traces"] > 0 and result["server_frame_period_ms"] > 0
