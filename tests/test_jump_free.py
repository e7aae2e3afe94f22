"""The free robot's squat jump (the default scenario ``jimi``): it lands by handing over to
the hop controller at the landing's touchdown, and goes on hopping.

Cost: one in-process jump on the emulator's simulated clock, 4.6 s of plant time (about 5 s
of CPU); the rest is arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.balance.controller import FALLEN_PITCH_RAD, HopController
from backend.balance.errors import BalanceError
from backend.balance.jump import JumpController, JumpParams
from backend.balance.metrics import touchdown_indices
from backend.balance.state import Phase, RobotState
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, JOINT_TORQUE_LIMIT_NM, HypoSeaParams
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from console.hop_run import run_jump
from console.jump_report import after_landing


def test_free_jump_lands_and_ends_in_hopping() -> None:
    # Issue 8's squat jump on the free robot: before the hand-over it reached 0.167 m and
    # tumbled (the body at 2.3 rad). Handed to the hop controller at the landing's touchdown,
    # it lands and hops on in the hop's band, the body within the controller's guard throughout.
    report = run_jump("jimi", seed=0)
    assert not report["fell"]
    assert report["max_pitch_rad"] < FALLEN_PITCH_RAD
    assert report["jump_height_m"] > 0.18
    hops = report["after_landing"]
    assert hops is not None and hops["hops"] >= 6
    # Hopping means hops after the landing, not the hop controller merely in charge.
    assert report["ended_in"] == "hopping"
    assert 2.0 <= hops["hop_hz"] <= 2.3
    # The apex comes in the jump's own flight, the hand-over as the foot comes down to the
    # landing (the land stage, just before the plant's touchdown).
    stages = report["stages"]
    assert stages["push"] < stages["apex"] < hops["landing_s"]
    assert stages["push"] < stages["hop"] < hops["landing_s"]
    assert max(report["peak_torque_nm"].values()) < JOINT_TORQUE_LIMIT_NM
    # The whole run, push, flight, landing and hops, keeps both joints within the table's
    # limit with 0.3 rad/s to spare (the knee peaked at 10.16-10.23 rad/s over seeds 0-3,
    # docs/balance-controller.md; handed over in the flight it landed at 11.48-11.55).
    assert max(report["peak_speed_rad_s"].values()) < JOINT_SPEED_LIMIT_RAD_S - 0.3


def test_touchdowns_skip_a_bounce_and_count_after_the_hand_over() -> None:
    rate = 1000.0
    t = np.arange(0.0, 1.0, 1.0 / rate)
    grf = np.zeros_like(t)
    grf[100:300] = 200.0  # a stance
    grf[320:400] = 150.0  # back down 20 ms later: a bounce, not a hop
    grf[500:700] = 200.0  # a hop
    grf[800:950] = 200.0  # another
    assert list(touchdown_indices(grf, rate)) == [100, 500, 800]
    pitch = np.full_like(t, 0.9)  # the jump's flight, before the landing
    pitch[500:] = 0.3
    report = after_landing(t, grf, pitch, from_s=0.45, rate_hz=rate)
    assert report is not None
    assert report["landing_s"] == pytest.approx(0.5)
    assert report["hops"] == 1
    assert report["hop_hz"] == pytest.approx(1.0 / 0.3)
    assert report["max_pitch_rad"] == pytest.approx(0.3)
    assert after_landing(t, np.zeros_like(t), pitch, from_s=0.0, rate_hz=rate) is None


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"handover_before_touchdown_s": 0.0}, "handover_before_touchdown_s"),
        ({"hop_landing_stance_s": float("nan")}, "hop_landing_stance_s"),
        ({"hop_landing_leg_m": 0.64}, "extension guard"),
        ({"stance_pitch_lean_rad": 1.0}, "within 0.5 rad"),
        ({"flight_pitch_weight": -0.1}, "flight_pitch_weight"),
        ({"touchdown_speed_margin": 1.2}, "touchdown_speed_margin is a share of the speed cap"),
    ],
)
def test_jump_params_refuse_bad_hand_over_values(kwargs: dict[str, object], says: str) -> None:
    with pytest.raises(BalanceError, match=says):
        JumpParams(**kwargs)  # type: ignore[arg-type]


def _airborne_state(t_s: float) -> RobotState:
    # The robot 0.9 m up and falling, the foot 0.6 m below the centre of mass.
    return RobotState(
        t_s=t_s,
        q=np.zeros(5),
        v=np.zeros(5),
        com_xz=(0.12, 0.9),
        com_v_xz=(0.05, -1.0),
        foot_xz=(0.1, 0.3),
        foot_v_xz=(0.05, -1.0),
        angular_momentum_nms=0.0,
    )


def test_hop_controller_takes_over_in_flight_without_a_stride() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    hop = HopController(dyn)
    hop.take_over_in_flight(_airborne_state(3.2))
    assert hop.phase is Phase.FLIGHT  # no STAND stage: straight into the swing
    assert hop._t_phase == 3.2 and hop._t0 == 3.2 and hop._x0 == pytest.approx(0.12)
    assert hop._liftoff_rel == pytest.approx((-0.02, -0.6))
    # Not a lift-off: no stride starts, so the placement integral has nothing to average.
    assert hop.liftoffs == [] and hop._last_liftoff is None
    assert hop.touchdowns == []


def test_hop_controller_takes_over_in_stance() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    hop = HopController(dyn)
    hop.take_over_in_stance(_airborne_state(3.5))
    assert hop.phase is Phase.STANCE
    assert hop._t_phase == 3.5 and hop._t0 == 3.5 and hop._x0 == pytest.approx(0.12)
    assert hop.touchdowns == [3.5] and hop.liftoffs == []
    assert hop._vx_touchdown == pytest.approx(0.05)


@pytest.mark.parametrize(("in_stance", "phase"), [(False, Phase.FLIGHT), (True, Phase.STANCE)])
def test_jump_hands_over_to_its_hop_controller(in_stance: bool, phase: Phase) -> None:
    # The hand-over itself (no simulation): the hop controller built with the jump, on the
    # landing's gait (a touchdown length other than the hop's own, so that it shows) and the
    # jump's torque limit, and the jump's phase now the hop's.
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    params = JumpParams(torque_limit_nm=50.0, hop_landing_leg_m=0.59)
    jump = JumpController(dyn, HypoSeaParams(), params=params)
    assert jump.hands_over and jump.hop is None
    jump._hand_over(_airborne_state(3.2), 3.2, in_stance=in_stance)
    hop = jump.hop
    assert hop is not None and jump.stage == "hop"
    assert jump.phase is hop.phase is phase
    assert hop.base_gait.stance_s == params.hop_landing_stance_s
    assert hop.base_gait.touchdown_leg_m == 0.59
    assert hop.gait.torque_limit_nm == 50.0
    assert hop.liftoffs == []
