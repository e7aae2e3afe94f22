"""Stance and flight inverse dynamics of seed 000 (part III), in the model's coordinates.

The seed writes the planar model with ``q_s = [theta_s, theta_t, theta_b, x_f, y_f]``: absolute
shank, thigh and body angles and the foot position, ``tau_j = [tau_k, tau_h]``,
``M qdd + C qd + g = D_j tau_j + J_f lambda_f`` with constant ``J_f`` and ``D_j``:

    J_f^T = [[0, 0, 0, 1, 0],       D_j^T = [[-1,  1, 0, 0, 0],    (tau_k)
             [0, 0, 0, 0, 1]]                [ 0, -1, 1, 0, 0]]    (tau_h)

Our generalized coordinates are MuJoCo's and pinocchio's (free mount shown):
``q = [x, z, pitch, hip, knee]``. The seed's x, y are our world x, z. The seed does not fix its
angle convention; we pin it down as counter-clockwise in that (x, y) plane (a rotation about
our -y), zero when the link is aligned as at q = 0 (body up, leg straight down). So

    theta_b = -pitch,  theta_t = -(pitch + hip),  theta_s = -(pitch + hip + knee),
    (x_f, y_f) = foot centre (x, z)(q).

With ``P = d q_s / d q`` (``seed_velocity_jacobian``), ``qd_s = P v`` and equal power gives
``Q = P^T Q_s`` for generalized forces. Then ``P^T D_j = [S_knee, S_hip]``: the seed's knee and
hip torques are exactly our knee and hip joint torques, same sign (the knee angle is
``theta_t - theta_s``, the hip angle ``theta_b - theta_t``); and ``P^T J_f = J_foot^T``: the
GRF enters through the foot Jacobian (rows x, z of ``world_J_foot``). Because ``J_foot``
depends on q here, a pinned foot reads ``J_foot qdd + Jdot v = 0`` where the seed has
``J_f^T qdd_s = 0``. Torques below are ordered (hip, knee), the model's joint order.

Block systems solved (``S`` selects hip and knee, ``f`` is the GRF on the foot, world x, z):

    stance  [M  -J^T  -S] [qdd]   [tau_v - C v - g]
            [J    0    0] [ f ] = [    -Jdot v    ]
            [0    I    0] [tau]   [      f_d      ]

    flight  [M  -S] [qdd]   [tau_v - C v - g]
            [J   0] [tau] = [ a_fd - Jdot v ]

``tau_v`` is the seed's extra generalized force (joint friction, springs), zero by default.
The seed's stance unknowns are ``[qdd, -lambda_f, tau_jd]``; ours carry ``f = lambda_f`` itself.
Like the seed, the foot is a point (the foot sphere's centre): on the plant's 2 cm sphere the
friction force acts at the contact point, a moment ``r F_x`` on the shank this model leaves out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from backend.robot.dynamics import FloatArray, JimiDynamics, frozen
from backend.robot.errors import RobotModelError
from backend.robot.scenario import Mount

#: Rows of the 3-D foot quantities that live in the sagittal plane (world x and z).
PLANAR_ROWS = (0, 2)
#: The seed's D_j (columns tau_k, tau_h) in the seed's coordinates.
SEED_D_J = frozen([[-1.0, 0.0], [1.0, -1.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
#: The seed's J_f (columns F_fx, F_fy) in the seed's coordinates.
SEED_J_F = frozen([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
#: Block systems worse conditioned than this are refused (leg singular or fully stretched).
MAX_CONDITION = 1e10


@dataclass(frozen=True, slots=True)
class StanceSolution:
    """Result of the stance inverse dynamics."""

    qdd: FloatArray
    """Generalized accelerations."""
    grf_n: FloatArray
    """Ground reaction force on the foot (world x, z) the solution assumes (= the desired)."""
    tau_nm: FloatArray
    """Joint torques (hip, knee)."""
    residual: float
    """Largest absolute residual of the block system."""


@dataclass(frozen=True, slots=True)
class FlightSolution:
    """Result of the flight inverse dynamics."""

    qdd: FloatArray
    """Generalized accelerations."""
    tau_nm: FloatArray
    """Joint torques (hip, knee)."""
    residual: float
    """Largest absolute residual of the block system."""


@dataclass(frozen=True, slots=True)
class _Contact:
    """M, C v + g, planar foot Jacobian and Jdot v at one state."""

    mass: FloatArray
    bias: FloatArray
    jac: FloatArray
    jdot_v: FloatArray


def _contact_terms(dyn: JimiDynamics, data: Any, q: FloatArray, v: FloatArray) -> _Contact:
    terms = dyn.terms(data, q, v)
    rows = list(PLANAR_ROWS)
    return _Contact(
        mass=terms.mass_matrix,
        bias=terms.coriolis_v + terms.gravity,
        jac=dyn.world_J_foot(data, q)[rows],
        jdot_v=dyn.world_Jdot_v_foot(data, q, v)[rows],
    )


def _planar2(x: npt.ArrayLike, what: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise RobotModelError(f"{what} must be 2 finite numbers (world x, z), got {x!r}")
    return a


def _passive(dyn: JimiDynamics, tau_passive: npt.ArrayLike | None) -> FloatArray:
    if tau_passive is None:
        return np.zeros(dyn.nv)
    a = np.asarray(tau_passive, dtype=np.float64)
    if a.shape != (dyn.nv,) or not np.isfinite(a).all():
        raise RobotModelError(f"tau_passive must be {dyn.nv} finite numbers, got {tau_passive!r}")
    return a


def _solve(a: FloatArray, b: FloatArray, what: str) -> tuple[FloatArray, float]:
    # The 1-norm condition number from the inverse the solution needs anyway: an SVD for
    # the 2-norm one cost twice the whole solve. Both agree within a factor n (9 here),
    # far inside the margin of MAX_CONDITION.
    try:
        inv = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        cond = math.inf
    else:
        cond = float(np.abs(a).sum(axis=0).max() * np.abs(inv).sum(axis=0).max())
    if not cond < MAX_CONDITION:
        raise RobotModelError(
            f"{what} inverse dynamics is singular here (condition number {cond:.3g}); "
            "the leg is probably fully stretched"
        )
    x = np.asarray(inv @ b, dtype=np.float64)
    return x, float(np.abs(a @ x - b).max())


def stance_inverse_dynamics(
    dyn: JimiDynamics,
    data: Any,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    grf_desired_n: npt.ArrayLike,
    tau_passive: npt.ArrayLike | None = None,
) -> StanceSolution:
    """Joint torques that make the ground push the pinned foot with ``grf_desired_n``.

    The foot must be on the ground (``J_foot v = 0``); the accelerations keep it there.
    """
    qa, va = dyn.check_state(q, v)
    f_d = _planar2(grf_desired_n, "grf_desired_n")
    c = _contact_terms(dyn, data, qa, va)
    n = dyn.nv
    a = np.zeros((n + 4, n + 4))
    a[:n, :n] = c.mass
    a[:n, n : n + 2] = -c.jac.T
    a[:n, n + 2 :] = -dyn.selection
    a[n : n + 2, :n] = c.jac
    a[n + 2 :, n : n + 2] = np.eye(2)
    b = np.concatenate((_passive(dyn, tau_passive) - c.bias, -c.jdot_v, f_d))
    x, residual = _solve(a, b, "stance")
    return StanceSolution(frozen(x[:n]), frozen(x[n : n + 2]), frozen(x[n + 2 :]), residual)


def flight_inverse_dynamics(
    dyn: JimiDynamics,
    data: Any,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    foot_acc_desired: npt.ArrayLike,
    tau_passive: npt.ArrayLike | None = None,
) -> FlightSolution:
    """Joint torques that give the foot centre the world acceleration ``foot_acc_desired``."""
    qa, va = dyn.check_state(q, v)
    a_d = _planar2(foot_acc_desired, "foot_acc_desired")
    c = _contact_terms(dyn, data, qa, va)
    n = dyn.nv
    a = np.zeros((n + 2, n + 2))
    a[:n, :n] = c.mass
    a[:n, n:] = -dyn.selection
    a[n:, :n] = c.jac
    b = np.concatenate((_passive(dyn, tau_passive) - c.bias, a_d - c.jdot_v))
    x, residual = _solve(a, b, "flight")
    return FlightSolution(frozen(x[:n]), frozen(x[n:]), residual)


def _require_free(dyn: JimiDynamics) -> None:
    if dyn.scenario.mount is not Mount.FREE:
        raise RobotModelError(
            f"the seed's coordinates need the free mount, not {dyn.scenario.mount.value!r}"
        )


def seed_coordinates(dyn: JimiDynamics, data: Any, q: npt.ArrayLike) -> FloatArray:
    """The seed's q_s = [theta_s, theta_t, theta_b, x_f, y_f] of our q (free mount only)."""
    _require_free(dyn)
    qa, _ = dyn.check_state(q)
    _, _, pitch, hip, knee = qa.tolist()
    foot = dyn.world_p_foot(data, qa)
    return frozen([-(pitch + hip + knee), -(pitch + hip), -pitch, foot[0], foot[2]])


def seed_velocity_jacobian(dyn: JimiDynamics, data: Any, q: npt.ArrayLike) -> FloatArray:
    """P = d q_s / d q, 5 x 5: the seed's velocities are P v (free mount only)."""
    _require_free(dyn)
    jac = dyn.world_J_foot(data, q)
    p = np.zeros((5, 5))
    p[0, 2:] = -1.0
    p[1, 2:4] = -1.0
    p[2, 2] = -1.0
    p[3:] = jac[list(PLANAR_ROWS)]
    return frozen(p)
