"""``jimi bench control``: its JSON keys (a contract for scripts, not timings) and refusals."""

from __future__ import annotations

import gc
import json

import pytest

from backend.control import ControlError
from backend.control.controllers import CONTROLLERS
from console.cli import main


def test_control_bench_reports_every_controller(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "control", "--seconds", "0.1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["tick_us"]) == set(CONTROLLERS)
    for name, stats in result["tick_us"].items():
        assert set(stats) == {"p50", "p99"}
        assert 0.0 < stats["p50"] <= stats["p99"], name
        assert result["cpu_tick_mean_us"][name] > 0.0
        cpu = result["cpu_tick_us"][name]
        assert set(cpu) == {"p50", "p99"} and 0.0 < cpu["p50"] <= cpu["p99"], name
        quiet, kept = result["unswitched_tick_us"][name], result["unswitched_ticks"][name]
        if kept:
            assert set(quiet) == {"p50", "p99"} and 0.0 < quiet["p50"] <= quiet["p99"], name
        else:
            assert quiet is None, name  # every tick was switched: no such figure
        # Every timed tick is either switched or kept, none twice.
        assert result["switched_ticks"][name] + kept == result["ticks_per_controller"], name
    assert result["target_us"] == 100.0
    assert result["worst_p50_us"] == max(s["p50"] for s in result["tick_us"].values())
    assert result["worst_p99_us"] == max(s["p99"] for s in result["tick_us"].values())
    assert result["all_under_target_p99"] == (result["worst_p99_us"] < 100.0)
    # 0.1 s is below the floor of 0.2 s a controller: 200 ticks each, in rounds of 50.
    assert result["ticks_per_controller"] == 200 and result["slice_ticks"] == 50
    assert result["warm_ticks_per_slice"] == 2
    assert result["rounds"] == 4
    assert result["ticks_run_per_controller"] == 200 + 4 * 2
    machine = result["machine"]
    assert set(machine) == {
        "loadavg_1m", "busy_cores", "bench_cores", "other_cores", "steal_percent"
    }  # fmt: skip
    assert machine["bench_cores"] > 0.0


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), 1e4])
def test_control_bench_refuses_a_bad_duration(seconds: float) -> None:
    from bench.control import run_control_bench

    with pytest.raises(ControlError, match="seconds"):
        run_control_bench(seconds=seconds)


def test_only_collections_inside_timed_ticks_are_counted() -> None:
    from bench.control import _Rig

    # The collector after every allocation: it runs in the ticks and in the plant's steps
    # between them; a counter around the whole run would count both.
    rig = _Rig("pid")
    runs = [0]

    def count(phase: str, info: dict[str, int]) -> None:
        runs[0] += phase == "start"

    threshold = gc.get_threshold()
    gc.callbacks.append(count)
    gc.set_threshold(1)
    try:
        rig.run(20, 2, runs)
    finally:
        gc.set_threshold(*threshold)
        gc.callbacks.remove(count)
    assert 0 < rig.collected < runs[0]
    assert len(rig.wall_ns) == 20
