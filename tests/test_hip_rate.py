"""The running hip cap's force (``backend.balance.hip_rate``) on the free robot's model."""

from __future__ import annotations

import numpy as np
import pytest

from backend.balance.hip_rate import HIP, hip_acc_bounds, stance_grf_for_hip_rate
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.inverse_dynamics import PLANAR_ROWS, stance_inverse_dynamics
from backend.robot.scenario import Mount, Scenario

ROWS = list(PLANAR_ROWS)


def _moment(lever: tuple[float, float], grf: tuple[float, float]) -> float:
    return lever[0] * grf[1] - lever[1] * grf[0]


def test_hip_bounds_let_the_rate_reach_the_cap_at_the_horizon_only() -> None:
    lo, hi = hip_acc_bounds(9.0, 10.0, 0.02)
    assert hi == pytest.approx(50.0) and lo == pytest.approx(-950.0)
    assert hip_acc_bounds(11.0, 10.0, 0.0)[1] == pytest.approx(-200.0)  # horizon floor 5 ms


def test_capped_force_keeps_its_moment_and_meets_the_bound_or_stops_at_zero() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    data = dyn.create_data()
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        q = np.array(dyn.home()) + rng.uniform(-0.3, 0.3, dyn.nv)
        jac = dyn.world_J_foot(data, q)[ROWS]
        v = rng.uniform(-3.0, 3.0, dyn.nv)
        v -= np.linalg.pinv(jac) @ (jac @ v)  # the foot at rest
        com = dyn.world_p_com(data, q)
        foot = dyn.world_p_foot(data, q)
        lever = (float(com[0] - foot[0]), float(com[2] - foot[2]))
        grf = (rng.uniform(-40.0, 40.0), rng.uniform(20.0, 250.0))
        a0 = float(stance_inverse_dynamics(dyn, data, q, v, np.array(grf)).qdd[HIP])
        hi = a0 - 20.0  # always asks for less hip acceleration than the force gives
        (fx, fz), solved = stance_grf_for_hip_rate(dyn, data, q, v, grf, lever, hi)
        a = float(stance_inverse_dynamics(dyn, data, q, v, np.array([fx, fz])).qdd[HIP])
        if (fx, fz) == grf:
            assert solved is not None and float(solved.qdd[HIP]) == a0  # the solve handed back
            continue  # more push would slow the hip here: nothing to take away
        assert solved is None  # lowered: no solve at the new force
        checked += 1
        assert 0.0 <= fz < grf[1]
        # The moment about the centre of mass (the momentum rule's tau_c) is kept.
        assert _moment(lever, (fx, fz)) == pytest.approx(_moment(lever, grf), abs=1e-9)
        assert a == pytest.approx(hi, abs=1e-6) or (fz == 0.0 and a > hi)
        # A bound the force already meets changes nothing.
        (same, here) = stance_grf_for_hip_rate(dyn, data, q, v, grf, lever, a0 + 1.0)
        assert same == grf and here is not None
        assert np.array_equal(
            here.tau_nm, stance_inverse_dynamics(dyn, data, q, v, np.array(grf)).tau_nm
        )
    assert checked >= 10
