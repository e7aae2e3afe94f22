"""The benchmarks' JSON keys are a contract for scripts outside the project (not timings)."""

from __future__ import annotations

import json

import pytest

from bench.affinity import available_cpus
from bench.flow import run_flow_bench
from bench.wire import run_wire_bench
from console.cli import main as jimi
from drivers.errors import DriverError


def test_wire_bench_reports_its_keys() -> None:
    result = run_wire_bench(boards=2, rate_hz=1000, seconds=0.5)
    assert {"received_hz", "lost_frames", "malformed", "latency_us", "cpu_percent"} <= set(result)
    assert set(result["latency_us"]) == {"p50", "p99", "max"}
    assert result["received_hz"] > 0 and result["malformed"] == 0
    json.dumps(result)


def test_flow_bench_reports_its_keys() -> None:
    own_cores = available_cpus()
    result = run_flow_bench(boards=1, seconds=0.5)
    assert {"latency_us", "longest_pause_ms"} <= set(result)
    assert set(result["latency_us"]) == {"p50", "p99", "max"}
    assert result["power_terms_hz"] > 0 and result["faulted_flows"] == []
    assert result["recorder"]["frames"] > 0
    turns = result["loop_turn_ms"]
    # Quantiles of the binned turns stay in order and the exact counts agree with them.
    assert turns["turns"] > 0 and 0 < turns["p50"] <= turns["p99"] <= turns["max"]
    assert 0 <= turns["over_2ms"] <= turns["turns"]
    assert (turns["over_2ms"] > 0) == (turns["max"] > 2.0)
    # The longest pause is the worse of the two views, as the bench's docstring promises.
    assert result["longest_pause_ms"] == max(result["pause_ms"]["max"], turns["max"])
    assert set(result["cpu_per_frame_us"]) == {"p50", "p99", "max"}
    assert set(result["sample_to_power_us"]) == {"p50", "p99", "max"}
    long = result["long_turns"]
    assert long["turns"] == turns["over_2ms"] and long["preempted"] + long["busy"] <= long["turns"]
    # The loop thread's CPU per turn, turn for turn: never more turns, nor a longer one. The
    # two come from different kernel clocks (the scheduler's run time of the thread and
    # CLOCK_MONOTONIC), which on a virtual machine disagree by some 15 us at times (a 1.034 ms
    # CPU turn in a 1.019 ms wall turn): hence the 50 us beside the 1 %.
    cpu = result["loop_turn_cpu_ms"]
    assert set(cpu) == {"p50", "p99", "max", "over_1ms"}
    assert 0 < cpu["p50"] <= cpu["p99"] <= cpu["max"] <= turns["max"] * 1.01 + 0.05
    # The cores each part was left on, read back: the loop's own apart from the boards' and
    # the writer's where there are two or more; the caller gets its cores back.
    cores = result["cpu_affinity"]
    assert result["cpu_pinned"] is (len(own_cores) >= 2)
    if result["cpu_pinned"]:
        assert cores["host"] == list(own_cores[:1])
        assert cores["boards"] == cores["writer"] == list(own_cores[1:])
    assert available_cpus() == own_cores
    machine = result["machine"]
    assert set(machine) == {
        "loadavg_1m", "busy_cores", "bench_cores", "other_cores", "steal_percent",
        "probe_mode", "probe_realtime", "probe_period_us", "probe_cores", "probe_samples",
        "probe_late_us",
        "probe_longest_stall_ms", "probe_stalls_over_1ms", "probe_stalls_over_2ms",
        "probe_stalls_dropped", "probe_stalls_listed_s", "loop_pauses_over_2ms",
        "loop_pauses_timed",
        "loop_pauses_with_probe_stall", "loop_pauses_explained_by_probe",
        "loop_cpu_pauses_over_2ms", "loop_cpu_pauses_with_probe_stall",
        "loop_cpu_pauses_explained_by_probe",
    }  # fmt: skip
    assert machine["bench_cores"] > 0 and machine["other_cores"] >= 0
    # The jitter probe sat beside the loop's core for the window.
    assert machine["probe_mode"] == "sleep" and machine["probe_samples"] > 0
    if result["cpu_pinned"]:
        assert machine["probe_cores"] == cores["boards"]
    # The loop's pauses set beside its stalls, against counts kept apart from them: the turns'
    # own histogram (every long turn's times were kept), the CPU histogram's max and count,
    # the probe's own count of stalls.
    assert machine["loop_pauses_timed"] == turns["over_2ms"]
    assert (machine["loop_cpu_pauses_over_2ms"] > 0) == (cpu["max"] > 2.0)
    assert machine["loop_cpu_pauses_over_2ms"] <= cpu["over_1ms"]
    judged = (
        "loop_pauses_with_probe_stall", "loop_pauses_explained_by_probe",
        "loop_cpu_pauses_with_probe_stall", "loop_cpu_pauses_explained_by_probe",
    )  # fmt: skip
    if not machine["probe_realtime"]:
        assert all(machine[key] is None for key in judged)
    elif machine["probe_stalls_over_1ms"] == 0:
        assert all(machine[key] == 0 for key in judged)
    json.dumps(result)


def test_flow_bench_names_the_callbacks_of_its_long_turns() -> None:
    result = run_flow_bench(boards=1, seconds=0.3, record=False, probe=None, trace_handles=True)
    assert "probe_mode" not in (result["machine"] or {})
    every, busy = result["long_turn_callbacks"], result["busy_turn_callbacks"]
    for kept in (every, busy):
        assert set(kept) == {"turns", "dropped", "most_cpu_by", "first"}
        assert len(kept["first"]) == min(kept["turns"], 20)
        for turn in kept["first"]:
            assert set(turn) == {"wall_ms", "cpu_ms", "callbacks", "top"}
            assert turn["wall_ms"] > 2.0 and len(turn["top"]) <= 4
        assert sum(by["turns"] for by in kept["most_cpu_by"].values()) <= kept["turns"]
    # Every turn over 2 ms is kept or counted as dropped, as the turns' own histogram counts.
    assert every["turns"] + every["dropped"] == result["loop_turn_ms"]["over_2ms"]
    assert busy["turns"] + busy["dropped"] <= every["turns"] + every["dropped"]
    assert (busy["turns"] > 0) == (result["loop_turn_cpu_ms"]["max"] > 2.0)
    json.dumps(result)


def test_flow_bench_without_affinity_leaves_every_part_on_every_core() -> None:
    result = run_flow_bench(boards=1, seconds=0.3, record=True, affinity=False)
    cores = result["cpu_affinity"]
    assert result["cpu_pinned"] is False
    assert cores["host"] == cores["boards"] == cores["writer"] == list(available_cpus())
    assert result["power_terms_hz"] > 0


@pytest.mark.parametrize(
    "kwargs",
    [{"boards": 0}, {"seconds": 0}, {"rate_hz": 3000}, {"host": "10.0.0.1"}],
)
def test_wire_bench_refuses_what_it_cannot_measure(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {"boards": 1, "rate_hz": 1000, "seconds": 1, **kwargs}
    with pytest.raises(DriverError):
        run_wire_bench(**args)  # type: ignore[arg-type]


def test_cli_bench_refuses_a_non_loopback_host(capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(["bench", "wire", "--host", "192.0.2.1", "--seconds", "1"]) == 2
    assert "loopback" in capsys.readouterr().err


def test_bench_sim_and_sim_report_their_keys(capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(["bench", "sim", "--seconds", "0.3"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"realtime_factor", "physics_hz", "pinocchio_us"}
    assert set(result["pinocchio_us"]) == {"p50", "p99"} and result["realtime_factor"] > 0
    assert jimi(["sim", "--scenario", "stand", "--seconds", "0.3", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert {"realtime_factor", "energy_drift", "grf", "blew_up"} <= set(run)
    assert run["blew_up"] is False


def test_identify_bench_reports_its_keys() -> None:
    """One draw (about 5 s of CPU): the keys, and coverage counted per parameter."""
    from bench.identify_draws import CHECKED, run_identify_bench

    result = run_identify_bench(draws=1)
    assert result["draws"] == 1 and set(result["parameters"]) == set(CHECKED)
    (draw,) = result["runs"]
    assert draw["seed"] == 2919216535 and 0.5 < draw["r_dt_over_l"] < 0.6
    for name, summary in result["parameters"].items():
        assert set(summary) == {"worst_error_pct", "widest_half_width_pct", "covered"}
        assert summary["covered"] == int(draw["parameters"][name]["covered"])
        assert abs(summary["worst_error_pct"]) < 5.0  # issue 4's bound
    json.dumps(result)
