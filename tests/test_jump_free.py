"""The free robot's squat jump (the default scenario ``jimi``): it lands by handing over to
the hop controller in the flight, and goes on hopping.

Cost: two in-process jumps on the emulator's simulated clock, 4.6 s and 2.6 s of plant time
(about 7 s and 4 s of CPU); the rest is arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.balance.controller import FALLEN_PITCH_RAD
from backend.balance.errors import BalanceError
from backend.balance.jump import JumpParams
from backend.hyposea import JOINT_TORQUE_LIMIT_NM
from console.hop_run import run_jump
from console.jump_report import after_landing, touchdown_indices


def test_free_jump_lands_and_ends_in_hopping() -> None:
    # Issue 8's squat jump on the free robot: before the hand-over it reached 0.167 m and
    # tumbled (the body at 2.3 rad). Handed to the hop controller 0.3 s before touchdown, it
    # lands and hops on in the hop's band, the body within the controller's guard throughout.
    report = run_jump("jimi", seed=0)
    assert not report["fell"]
    assert report["ended_in"] == "hopping"
    assert report["max_pitch_rad"] < FALLEN_PITCH_RAD
    assert report["jump_height_m"] > 0.18
    hops = report["after_landing"]
    assert hops is not None and hops["hops"] >= 6
    assert 2.0 <= hops["hop_hz"] <= 2.3
    assert max(report["peak_torque_nm"].values()) < JOINT_TORQUE_LIMIT_NM


def test_free_jump_without_the_hand_over_falls() -> None:
    # The jump's own flight and landing leave the take-off's angular momentum to turn the
    # body: what the hand-over (with the take-off's unloading rule) fixes.
    report = run_jump("jimi", seed=0, params=JumpParams(hop_in_flight=False))
    assert report["fell"]
    assert report["ended_in"] == "fall"
    assert report["after_landing"] is None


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
    ],
)
def test_jump_params_refuse_bad_hand_over_values(kwargs: dict[str, float], says: str) -> None:
    with pytest.raises(BalanceError, match=says):
        JumpParams(**kwargs)  # type: ignore[arg-type]
