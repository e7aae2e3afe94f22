"""The squat jump's bound from the model (``backend.balance.jump_bound``), checked against
the model's own kinematics, with no plant: about 0.5 s of CPU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.balance.errors import BalanceError
from backend.balance.jump_bound import (
    _upright_q,
    jump_bound,
    upright_path,
)
from backend.hyposea import HypoSeaParams, rotor_joint_speed_rad_s
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario


@pytest.fixture(scope="module")
def dyn() -> JimiDynamics:
    return JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.BOOM))


def test_the_path_keeps_the_centre_of_mass_over_the_foot(dyn: JimiDynamics) -> None:
    path = upright_path(dyn)
    data = dyn.create_data()
    for i in range(0, len(path.knee_rad), 60):
        q = np.zeros(dyn.nv)
        q[-2], q[-1] = path.hip_rad[i], path.knee_rad[i]
        com, foot = dyn.world_p_com(data, q), dyn.world_p_foot(data, q)
        assert abs(com[0] - foot[0]) < 1e-9
        assert abs(com[2] - foot[2] - path.height_m[i]) < 1e-12
    # The leg lengthens as the knee straightens, ever more slowly.
    assert np.all(np.diff(path.height_m) > 0.0)
    assert abs(path.dz_dknee_m[-1]) < abs(path.dz_dknee_m[0])
    # A value that flows: its arrays are read-only.
    for name in (
        "knee_rad",
        "hip_rad",
        "height_m",
        "dz_dknee_m",
        "dhip_dknee",
        "force_max_n",
        "rise_per_joint_speed_m",
    ):
        with pytest.raises(ValueError, match="read-only"):
            getattr(path, name)[0] = 0.0


def test_the_speed_limit_sets_the_bound(dyn: JimiDynamics) -> None:
    b = jump_bound(dyn)
    # Taking off at the bound's pose with its speed, no joint exceeds 10.6 rad/s. The joint
    # speeds come from the model, not from the path's sampled slopes that the bound clipped
    # with: central differences of the centre of mass's height over the foot, and of the hip
    # angle, along the upright pose 0.1 mrad either side of the take-off knee angle.
    data = dyn.create_data()

    def height_and_hip(knee_rad: float) -> tuple[float, float]:
        q = _upright_q(dyn, data, knee_rad)
        com, foot = dyn.world_p_com(data, q), dyn.world_p_foot(data, q)
        return float(com[2] - foot[2]), float(q[-2])

    step = 1e-4
    (z_hi, hip_hi), (z_lo, hip_lo) = (
        height_and_hip(b.takeoff_knee_rad + step),
        height_and_hip(b.takeoff_knee_rad - step),
    )
    knee_speed = b.takeoff_speed_mps / abs((z_hi - z_lo) / (2 * step))
    hip_speed = knee_speed * abs((hip_hi - hip_lo) / (2 * step))
    # Within the limit up to the path's sampling (0.005 rad: 2e-6 of the speed), and at it:
    # the speed limit, not the torque, ends the push.
    assert 10.5 < knee_speed <= 10.6 * (1 + 1e-5)
    assert hip_speed < knee_speed
    apex = b.takeoff_com_above_foot_m + b.takeoff_speed_mps**2 / (2 * 9.81)
    assert math.isclose(b.height_m, apex - b.standing_com_above_foot_m, abs_tol=1e-12)
    # The torque alone would allow far more: the speed limit binds, and 36 cm is beyond it.
    assert b.torque_only_height_m > 2.0 * b.height_m
    assert b.height_m < 0.36 < jump_bound(dyn, speed_limit_rad_s=13.0).height_m
    assert 10.6 < b.knee_speed_for_seed_rad_s < 13.0
    # That knee speed is a least figure: the torque-limited push from the squat does not
    # reach the take-off speed it needs in time at that limit (0.349 m), 13 rad/s does.
    at_seed = jump_bound(dyn, speed_limit_rad_s=b.knee_speed_for_seed_rad_s)
    assert b.height_m < at_seed.height_m <= 0.36


def test_the_rotor_reaches_only_five_rad_s_at_the_joint() -> None:
    # 25.6 V / (0.3 V s/rad x 17): the back-EMF limit, not a clamp in the controller.
    assert rotor_joint_speed_rad_s(HypoSeaParams()) == pytest.approx(5.02, abs=0.01)


@pytest.mark.parametrize("kwargs", [{"speed_limit_rad_s": 0.0}, {"torque_limit_nm": math.nan}])
def test_bound_refuses_bad_limits(dyn: JimiDynamics, kwargs: dict[str, float]) -> None:
    with pytest.raises(BalanceError, match="must be a finite number > 0"):
        jump_bound(dyn, **kwargs)


def test_the_bound_takes_a_path_already_sampled(dyn: JimiDynamics) -> None:
    # The jump controller samples the path once for its push and its bound.
    path = upright_path(dyn)
    assert jump_bound(dyn, path=path) == jump_bound(dyn)
    assert jump_bound(dyn, speed_limit_rad_s=13.0, path=path) == jump_bound(
        dyn, speed_limit_rad_s=13.0
    )
    with pytest.raises(BalanceError, match=r"sampled within 65\.0 Nm"):
        jump_bound(dyn, torque_limit_nm=50.0, path=path)
