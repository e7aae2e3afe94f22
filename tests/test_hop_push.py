"""The pushed-run rule's parts (``backend.balance.push``): detection from the estimate and the
flight solve's hip bound. Model and arithmetic only (instant); the runs that measure the rule
are in docs/balance-controller.md, and ``tests/test_hop_running.py`` checks that the unpushed
run never enters it."""

from __future__ import annotations

import numpy as np
import pytest

from backend.balance.errors import BalanceError
from backend.balance.hip_rate import HIP
from backend.balance.pitch import flight_weighted_torques
from backend.balance.push import PushRule, pushed_in_flight, pushed_in_stance
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario


def test_a_flight_push_is_a_change_of_the_ballistic_speed_or_of_the_momentum() -> None:
    rule = PushRule()
    liftoff = (1.02, -0.01)
    assert not pushed_in_flight(rule, liftoff, (1.02 + 0.29, -0.01 + 0.11))
    assert pushed_in_flight(rule, liftoff, (1.02 + 0.31, -0.01))  # speed, either way
    assert pushed_in_flight(rule, liftoff, (1.02 - 0.31, -0.01))
    assert pushed_in_flight(rule, liftoff, (1.02, -0.01 + 0.13))  # momentum, either way
    assert pushed_in_flight(rule, liftoff, (1.02, -0.01 - 0.13))


def test_a_stance_push_is_a_speed_far_from_the_command() -> None:
    rule = PushRule()
    assert not pushed_in_stance(rule, 1.45, 1.0)
    assert pushed_in_stance(rule, 1.55, 1.0)
    assert pushed_in_stance(rule, 0.45, 1.0)
    assert not pushed_in_stance(rule, -0.45, 0.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"flight_speed_jump_mps": 0.0},
        {"flight_momentum_jump_nms": float("nan")},
        {"flight_weights": (1.0, -1.0, 1.0)},
        {"hip_rate_cap_rad_s": float("inf")},
    ],
)
def test_push_rule_refuses_bad_values(kwargs: dict[str, object]) -> None:
    name = next(iter(kwargs))
    with pytest.raises(BalanceError, match=f"push rule {name} must be finite and > 0"):
        PushRule(**kwargs)  # type: ignore[arg-type]


def _hip_acc(
    dyn: JimiDynamics, data: object, q: np.ndarray, v: np.ndarray, tau: np.ndarray
) -> float:
    terms = dyn.terms(data, q, v)
    qdd = np.linalg.solve(terms.mass_matrix, dyn.selection @ tau - terms.coriolis_v - terms.gravity)
    return float(qdd[HIP])


def test_flight_solve_holds_the_hip_at_the_bound_it_would_pass() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    data = dyn.create_data()
    q = dyn.home()
    v = np.array([1.0, 0.5, 0.3, 8.0, -3.0])
    weights = (0.3, 0.3, 3.0)
    # A pitch task that asks the hip for a large acceleration (the leg takes the body's turn).
    free = flight_weighted_torques(dyn, data, q, v, (0.0, -9.81), -200.0, weights)
    acc = _hip_acc(dyn, data, q, v, free)
    assert abs(acc) > 50.0
    lo, hi = (-abs(acc) / 2, abs(acc) / 2)
    held = flight_weighted_torques(dyn, data, q, v, (0.0, -9.81), -200.0, weights, (lo, hi))
    bound = hi if acc > 0 else lo
    assert _hip_acc(dyn, data, q, v, held) == pytest.approx(bound, rel=1e-4)
    # Within the range the bound changes nothing.
    wide = flight_weighted_torques(
        dyn, data, q, v, (0.0, -9.81), -200.0, weights, (-2 * abs(acc), 2 * abs(acc))
    )
    assert wide == pytest.approx(free, abs=1e-12)
