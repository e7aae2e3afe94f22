"""Keeping the hip's link rate within a bound at a running lift-off: the stance's ground force,
chosen nearest what the rules ask for.

Running at 1.0 m/s the hip link turns fastest at lift-off, where the thigh sweeps back in the
world while the body pitches back (the hip's rate is the thigh's world rate minus the body's
pitch rate), and in mid-flight, where the swing brings the thigh forward and the conserved
angular momentum pitches the body forward. With the foot pinned, every acceleration of the
stance is affine in the ground force, so a bound on the hip's acceleration is one linear
condition on it. The lift-off peak is the one that passed 10.6 rad/s; the swing's stayed
within about 10.2.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.robot.dynamics import FloatArray, JimiDynamics
from backend.robot.inverse_dynamics import StanceSolution, stance_inverse_dynamics

#: Index of the hip link in the free robot's coordinates (x, z, pitch, hip, knee).
HIP = 3


def hip_acc_bounds(rate_rad_s: float, cap_rad_s: float, horizon_s: float) -> tuple[float, float]:
    """The hip accelerations that keep its rate within +-``cap_rad_s`` over ``horizon_s``
    (at least 5 ms): the rate may reach the cap at the horizon's end, not before."""
    h = max(horizon_s, 0.005)
    return (-cap_rad_s - rate_rad_s) / h, (cap_rad_s - rate_rad_s) / h


def stance_grf_for_hip_rate(
    dyn: JimiDynamics,
    data: Any,
    q: FloatArray,
    v: FloatArray,
    grf_n: tuple[float, float],
    lever_xz: tuple[float, float],
    hi_rad_s2: float,
) -> tuple[tuple[float, float], StanceSolution | None]:
    """The ground force ``grf_n`` with its vertical part lowered (never raised, never below
    zero) until the stance solve's hip acceleration is at most ``hi_rad_s2``; and the stance
    solve at that force when it is ``grf_n`` itself (None when it was lowered), so that the
    caller does not solve the same force again.

    The force moves along ``(dx / dz, 1)``, ``lever_xz`` = (dx, dz) from the foot to the centre
    of mass: its moment about the centre of mass, the momentum rule's ``tau_c``, stays as it
    was; only the push along the leg, which extends the knee and turns the thigh, gives way.
    """
    fx, fz = grf_n
    dx, dz = lever_xz
    along = dx / dz
    here = stance_inverse_dynamics(dyn, data, q, v, np.array([fx, fz]))
    a0 = float(here.qdd[HIP])
    if a0 <= hi_rad_s2:
        return grf_n, here
    a1 = float(stance_inverse_dynamics(dyn, data, q, v, np.array([fx + along, fz + 1.0])).qdd[HIP])
    per_n = a1 - a0
    if per_n <= 1e-9:
        return grf_n, here  # less push would not slow the hip here
    s = max((hi_rad_s2 - a0) / per_n, -fz)
    return (fx + along * s, fz + s), None
