"""The free robot runs at 1.0 m/s (issue 8's running item) on the table motor.

In-process on the emulator's simulated clock (deterministic). Cost: one 10 s run, about
12 s of CPU; the gait and hip-cap checks are instant.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from backend.balance.controller import ControlOutput, HopController
from backend.balance.errors import BalanceError
from backend.balance.gait import GaitParams, HopCommand
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S
from console.hop_run import run_local
from console.hop_setup import hop_controller, hop_params
from sim.jimi_sea_plant import JimiSeaPlant
from sim.motors import PANEL, TABLE, Motor


def test_free_robot_on_the_table_motor_reaches_and_holds_one_metre_per_second() -> None:
    # Before the stride's speed integral in the touchdown place, the strides settled at
    # 0.47-0.52 m/s (Raibert's proportional term leaves the stance's braking); before the
    # running schedule (touchdown leg, guard, stance time, swing share moving with the speed)
    # the knee reached 12.5 rad/s and the hip 13.6. The command ramps at 0.15 m/s^2 (1.0 at
    # 6.7 s); from 7.5 s every stride is within 5 % of it (measured 0.993-1.003 m/s).
    # Motion-capture seed 1: the one whose hip went furthest (10.92 rad/s in 30 s, 10.47 in
    # these 10 s) before the hip's cap at lift-off.
    pushed: list[float] = []

    def tick(out: ControlOutput, plant: JimiSeaPlant) -> None:
        if out.pushed:
            pushed.append(plant.time_s)

    report = run_local("jimi", 10.0, HopCommand(speed_mps=1.0), motor=TABLE, seed=1, on_tick=tick)
    assert not report["fell"]
    # Unpushed, the pushed-run rule (backend.balance.push) never acts: the gait is its own.
    assert pushed == []
    assert report["motor"]["name"] == "table"
    strides = [h for h in report["per_hop"] if h["t_s"] > 7.5]
    assert len(strides) >= 4
    assert all(abs(h["speed_mps"] - 1.0) <= 0.05 for h in strides)
    # About 2.1 hops/s: the strides' mean rate within 2.0-2.2 (single strides ran at up to
    # 2.22 over 30 s, the cap's cut shortening the flight after some).
    stride_s = sum(h["stance_s"] + h["flight_s"] for h in strides) / len(strides)
    assert 2.0 <= 1.0 / stride_s <= 2.2
    assert all(2.0 <= 1.0 / (h["stance_s"] + h["flight_s"]) <= 2.3 for h in strides)
    # Within the HypoSEA-v2's 10.6 rad/s and 65 Nm and the spring's 48 mm over the whole run;
    # the hip, capped at 10 rad/s in the stance, keeps 0.4 rad/s of it (the rate overshoots
    # the cap by up to 0.1 rad/s after lift-off). The hip's lift-off peak comes with every
    # stride at speed, so these 10 s show it: uncapped, its margin here was 0.13 rad/s.
    assert max(report["peak_speed_rad_s"].values()) <= JOINT_SPEED_LIMIT_RAD_S
    assert all(m > 0.0 for m in report["margins"].values())
    assert JOINT_SPEED_LIMIT_RAD_S - report["peak_speed_rad_s"]["hip"] >= 0.4


def test_running_schedule_moves_linearly_with_the_speed() -> None:
    gait = GaitParams()
    assert gait.running(0.0) == gait
    full = gait.running(-2.0)  # beyond running_speed_mps, either direction: the running values
    assert full.touchdown_leg_m == gait.running_touchdown_leg_m
    assert full.max_leg_m == gait.running_max_leg_m
    assert full.stance_s == gait.running_stance_s
    assert full.swing_done == gait.running_swing_done
    half = gait.running(0.5 * gait.running_speed_mps)
    for rest, run, mid in (
        (gait.touchdown_leg_m, gait.running_touchdown_leg_m, half.touchdown_leg_m),
        (gait.max_leg_m, gait.running_max_leg_m, half.max_leg_m),
        (gait.stance_s, gait.running_stance_s, half.stance_s),
        (gait.swing_done, gait.running_swing_done, half.swing_done),
    ):
        assert rest != run and mid == pytest.approx(0.5 * (rest + run))
    assert gait.running(-0.5 * gait.running_speed_mps) == half  # backward alike


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"running_touchdown_leg_m": 0.61}, "running_touchdown_leg_m < running_max_leg_m"),
        ({"running_stance_s": 0.6}, "running_stance_s"),
        ({"running_swing_done": 1.2}, "running_swing_done"),
        ({"running_speed_mps": 0.0}, "running_speed_mps"),
        ({"running_hip_rate_cap_rad_s": -1.0}, "running_hip_rate_cap_rad_s"),
        ({"hip_rate_horizon_s": float("nan")}, "hip_rate_horizon_s"),
    ],
)
def test_running_schedule_refuses_bad_values(kwargs: dict[str, float], says: str) -> None:
    with pytest.raises(BalanceError, match=says):
        GaitParams(**kwargs)


def _controller(motor: Motor, scenario: str = "jimi") -> HopController:
    return hop_controller(scenario, hop_params(motor).hyposea, HopCommand(), None)


def _at(t: float, x: float) -> SimpleNamespace:
    """The two fields of an estimate the speed target reads."""
    return SimpleNamespace(t_s=t, com_xz=(x, 0.9))


def test_only_the_free_robot_on_a_fast_motor_runs_the_new_gait() -> None:
    assert not _controller(PANEL)._fast_motor  # 5.0 rad/s no-load: the old path
    table = _controller(TABLE)
    assert table._fast_motor
    assert not table._fast_running  # in place: the old path
    table.set_command(HopCommand(speed_mps=1.0))
    assert table._fast_running
    boom = _controller(TABLE, "boom")
    boom.set_command(HopCommand(speed_mps=1.0))
    assert not boom._fast_running


def test_a_command_to_or_from_zero_mid_run_ramps() -> None:
    ctrl = _controller(TABLE)
    ctrl._x0 = 0.0
    for k in range(2001):  # 20 s in place (ticks of 10 ms)
        assert ctrl._speed_target(_at(0.01 * k, 0.0)) == 0.0
    ctrl.set_command(HopCommand(speed_mps=1.0))
    # The ramp starts now, not from the last time it ran (the first tick of the run).
    assert ctrl._speed_target(_at(20.01, 0.0)) == pytest.approx(0.0015)
    for k in range(2, 1000):
        ctrl._speed_target(_at(20.0 + 0.01 * k, 0.0))
    assert ctrl._speed_ref == 1.0
    ctrl.set_command(HopCommand())
    assert ctrl._speed_target(_at(30.01, 10.0)) == pytest.approx(0.997)  # 20 ms since 29.99 s
    assert ctrl._fast_running  # still running down: the running gait follows the ramp
    for k in range(2, 700):
        ctrl._speed_target(_at(30.0 + 0.01 * k, 10.0 + 0.01 * k))
    assert ctrl._speed_ref == 0.0 and not ctrl._fast_running
    stopped = ctrl._x0
    assert stopped is not None and stopped > 10.0  # hops in place where it stopped
    assert ctrl._speed_target(_at(37.0, stopped)) == 0.0


def test_the_placement_bias_is_dropped_when_the_run_turns_round() -> None:
    ctrl = _controller(TABLE)
    ctrl.set_command(HopCommand(speed_mps=1.0))
    ctrl._speed_ref = 1.0
    ctrl._integrate_placement(_at(10.0, 0.0), 10.0)
    ctrl._integrate_placement(_at(10.5, 0.4), 10.5)  # 0.8 m/s: 0.2 m/s short
    assert ctrl._placement_bias == pytest.approx(-0.05 * 0.2 * 0.5)
    ctrl.set_command(HopCommand(speed_mps=-1.0))
    ctrl._integrate_placement(_at(11.0, 0.6), 11.0)
    # A stride at +0.4 m/s against the ramped +1.0: only this stride's error, none carried.
    assert ctrl._placement_bias == pytest.approx(-0.05 * 0.6 * 0.5)
