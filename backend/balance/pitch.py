"""Stance inverse dynamics with the body's pitch as a task: the free robot's attitude rule.

With the foot pinned, the free robot has three degrees of freedom and two torques; the
seed's stance rule fixes both GRF components and lets the body's pitch follow. The body's
pitch is driven by the hip torque long before the centroidal moment acts on the whole robot,
so on the free robot we fix the vertical GRF and the body's pitch acceleration instead, and
the horizontal GRF comes out of the solve (the seed's ``tau_c`` is then what the solution
implies, reported, not imposed)::

    [M   -J^T  -S] [qdd]   [ -C v - g ]
    [J    0     0] [ f ] = [ -Jdot v  ]
    [0   e_z^T  0] [tau]   [   F_z    ]
    [e_p^T 0    0]         [ pitch_dd ]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.balance.hip_rate import HIP
from backend.robot.dynamics import FloatArray, JimiDynamics, frozen
from backend.robot.errors import RobotModelError

_XZ = [0, 2]
#: Index of the body pitch in the free robot's coordinates (x, z, pitch, hip, knee).
PITCH = 2
#: The friction coefficient a stance force stays within: the foot must not slip.
FRICTION_MU = 0.6


def pitch_acc_aim(
    pitch_rad: float, rate_rad_s: float, lean_rad: float, kp: float, kd: float
) -> float:
    """The pitch task's aimed acceleration [rad/s^2]: a PD law toward ``lean_rad``."""
    return -kp * (pitch_rad - lean_rad) - kd * rate_rad_s


def in_friction_cone(fx_n: float, fz_n: float) -> float:
    """The horizontal force ``fx_n`` clipped to the cone ``|fx| <= FRICTION_MU fz``."""
    return min(max(fx_n, -FRICTION_MU * fz_n), FRICTION_MU * fz_n)


def stance_pitch_dynamics(
    dyn: JimiDynamics,
    data: Any,
    q: FloatArray,
    v: FloatArray,
    vertical_n: float,
    pitch_acc: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(qdd, grf (x, z), tau (hip, knee)) giving F_z and the body's pitch acceleration."""
    terms = dyn.terms(data, q, v)
    jac = np.asarray(dyn.world_J_foot(data, q))[_XZ]
    jdot_v = np.asarray(dyn.world_Jdot_v_foot(data, q, v))[_XZ]
    n = dyn.nv
    a = np.zeros((n + 4, n + 4))
    a[:n, :n] = terms.mass_matrix
    a[:n, n : n + 2] = -jac.T
    a[:n, n + 2 :] = -dyn.selection
    a[n : n + 2, :n] = jac
    a[n + 2, n + 1] = 1.0
    a[n + 3, PITCH] = 1.0
    b = np.concatenate((-(terms.coriolis_v + terms.gravity), -jdot_v, [vertical_n, pitch_acc]))
    try:
        x = np.asarray(np.linalg.solve(a, b), dtype=np.float64)
    except np.linalg.LinAlgError as err:
        raise RobotModelError(f"stance pitch dynamics is singular here: {err}") from err
    return frozen(x[:n]), frozen(x[n : n + 2]), frozen(x[n + 2 :])


def flight_weighted_torques(
    dyn: JimiDynamics,
    data: Any,
    q: FloatArray,
    v: FloatArray,
    foot_acc: tuple[float, float],
    pitch_acc: float,
    weights: tuple[float, float, float],
    hip_acc_range: tuple[float, float] | None = None,
) -> FloatArray:
    """Flight torques (hip, knee) for three tasks with two torques, in weighted least squares:
    the foot's world acceleration (x, z) and the body's pitch acceleration.

    In flight ``M qdd + C v + g = S tau``; each task is affine in tau through
    ``qdd = M^-1 (S tau - C v - g)``. The free robot's body is light in pitch, so a swing that
    ignores it turns the body by tenths of a radian in one flight. ``hip_acc_range`` (lo, hi):
    where the solution's hip acceleration leaves it, the hip is held at the bound it passed
    and the three tasks share the one torque direction left.
    """
    terms = dyn.terms(data, q, v)
    jac = np.asarray(dyn.world_J_foot(data, q))[_XZ]
    jdot_v = np.asarray(dyn.world_Jdot_v_foot(data, q, v))[_XZ]
    m_inv_s = np.linalg.solve(terms.mass_matrix, dyn.selection)
    drift = np.linalg.solve(terms.mass_matrix, -(terms.coriolis_v + terms.gravity))
    rows = np.vstack((jac @ m_inv_s, m_inv_s[PITCH]))
    rhs = np.array([*foot_acc, pitch_acc]) - np.concatenate((jac @ drift + jdot_v, [drift[PITCH]]))
    w = np.asarray(weights, dtype=np.float64)
    tau, *_ = np.linalg.lstsq(rows * w[:, None], rhs * w, rcond=None)
    if hip_acc_range is not None:
        lo, hi = hip_acc_range
        hip_acc = float(m_inv_s[HIP] @ tau + drift[HIP])
        if not lo <= hip_acc <= hi:
            bound = min(max(hip_acc, lo), hi)
            # A row weighted far above the tasks: the bound holds to rounding.
            heavy = 1e3 * float(w.max(initial=1.0))
            rows = np.vstack((rows * w[:, None], heavy * m_inv_s[HIP]))
            rhs = np.concatenate((rhs * w, [heavy * (bound - drift[HIP])]))
            tau, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
    return frozen(tau)
