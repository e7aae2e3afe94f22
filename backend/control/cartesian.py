"""Cartesian control of the foot of the stand leg (task space: world x, z of the foot centre).

Inverse- and transpose-Jacobian schemes, resolved motion rate and resolved acceleration
control, and operational-space dynamics. The 2 x 2 Jacobian is singular with the leg straight
(knee at 0): every inverse here is damped least squares whose damping grows as the
manipulability |sin(knee)| falls below a threshold, and results carry a ``near_singular`` flag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from backend.control.errors import ControlError
from backend.control.joint import PdGains
from backend.control.leg import FloatArray, LegTerms, StandLeg, frozen, inverse2
from backend.control.trajectory import TrajectorySample

#: Below this manipulability (|sin(knee)|, about 3 degrees from straight) inverses are damped.
SINGULAR_MANIPULABILITY = 0.05
#: Largest damping (lambda^2 of the damped least squares, in m^2) reached at the singularity.
MAX_DAMPING_M2 = 1e-3


@dataclass(frozen=True, slots=True)
class JacobianInverse:
    """A (damped) inverse of J and whether the leg is near its straight-leg singularity."""

    inverse: FloatArray
    """J^T (J J^T + lambda^2 I)^-1; the exact inverse when lambda = 0."""
    damping_m2: float
    """lambda^2 used."""
    manipulability: float
    """|sin(knee)|: 1 at a right angle, 0 with the leg straight."""
    near_singular: bool
    """True when damping was needed (the inverse is then not exact)."""


def damped_inverse(
    leg: StandLeg, q: npt.ArrayLike, *, strict: bool = False, jacobian: FloatArray | None = None
) -> JacobianInverse:
    """Damped least-squares inverse of the foot Jacobian.

    The damping ramps from 0 at ``SINGULAR_MANIPULABILITY`` to ``MAX_DAMPING_M2`` at the
    singularity, so the inverse is exact away from it and bounded near it. With ``strict``,
    a near-singular pose raises ControlError instead.
    """
    jac = leg.jacobian(q) if jacobian is None else jacobian
    w = leg.manipulability(q, jac)
    near = w < SINGULAR_MANIPULABILITY
    if near and strict:
        raise ControlError(
            f"foot Jacobian near singular (leg almost straight): manipulability {w:.3g} < "
            f"{SINGULAR_MANIPULABILITY}"
        )
    damping = MAX_DAMPING_M2 * (1.0 - w / SINGULAR_MANIPULABILITY) ** 2 if near else 0.0
    # A = J J^T + lambda^2 I is 2 x 2: its inverse written out costs a tenth of linalg.inv's.
    (a, b), (c, d) = (jac @ jac.T).tolist()
    a, d = a + damping, d + damping
    det = a * d - b * c
    inv = jac.T @ np.array([[d, -b], [-c, a]]) / det
    return JacobianInverse(frozen(inv), damping, w, near)


def inverse_kinematics(
    leg: StandLeg,
    foot_target: npt.ArrayLike,
    q_guess: npt.ArrayLike,
    *,
    tolerance_m: float = 1e-10,
    max_iterations: int = 100,
) -> FloatArray:
    """Joint angles that put the foot at ``foot_target`` (x, z), by damped Newton steps.

    The branch (knee forward) is the one of ``q_guess``; an unreachable target raises.
    """
    target = np.asarray(foot_target, dtype=np.float64)
    q = np.array(q_guess, dtype=np.float64)
    for _ in range(max_iterations):
        err = target - leg.foot(q)
        if float(np.linalg.norm(err)) < tolerance_m:
            return frozen(q)
        q = q + damped_inverse(leg, q).inverse @ err
    raise ControlError(f"foot target {target.tolist()} not reached (out of the leg's reach?)")


def joint_reference(
    leg: StandLeg, foot_ref: TrajectorySample, q_guess: npt.ArrayLike
) -> TrajectorySample:
    """A Cartesian sample converted to joints (notes fig. 10.10).

    q_d = INVKIN(x_d), qd_d = J^-1 xd_d, qdd_d = J^-1 (xdd_d - Jdot qd_d).
    """
    q = inverse_kinematics(leg, foot_ref.position, q_guess)
    inv = damped_inverse(leg, q).inverse
    qd = inv @ foot_ref.velocity
    qdd = inv @ (foot_ref.acceleration - leg.jdot_v(q, qd))
    return TrajectorySample(foot_ref.t_s, q, frozen(qd), frozen(qdd))


def task_gain(name: str, value: npt.ArrayLike) -> FloatArray:
    """A 2 x 2 task-space gain (or desired impedance) from a scalar, a diagonal or a matrix.

    A gain this function made already (read-only, 2 x 2 float64) passes straight through:
    controllers convert their gains once, not every tick.
    """
    if (
        type(value) is np.ndarray
        and value.shape == (2, 2)
        and value.dtype == np.float64
        and not value.flags.writeable
    ):
        return value
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0 or a.shape == (2,):
        a = np.diag(np.broadcast_to(a, (2,)))
    if a.shape != (2, 2) or not np.isfinite(a).all():
        raise ControlError(f"{name} must be a scalar, 2 numbers or a 2 x 2 matrix, got {value!r}")
    return frozen(a)


def inverse_jacobian_control(
    leg: StandLeg,
    joint_gains: PdGains,
    foot_ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """Inverse-Jacobian scheme (fig. 10.12): dq = J^-1 (x_d - x) feeds a joint PD + g(q).

    The velocity loop acts on J^-1 xd_d - qd, so a moving target is followed without lag.
    """
    t = leg.terms(q, v)
    inv = damped_inverse(leg, q, jacobian=t.jacobian).inverse
    dq = inv @ (foot_ref.position - t.foot)
    dqd = inv @ foot_ref.velocity - np.asarray(v, dtype=np.float64)
    return frozen(joint_gains.kp * dq + joint_gains.kv * dqd + t.gravity)


def transpose_jacobian_control(
    leg: StandLeg,
    kp: npt.ArrayLike,
    kv: npt.ArrayLike,
    foot_ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    *,
    gravity: bool = True,
) -> FloatArray:
    """Transpose-Jacobian scheme (fig. 10.13): F = Kp (x_d - x) + Kv (xd_d - xd), tau = J^T F.

    No inverse is needed, so it stays defined at the singularity; g(q) is added when asked.
    """
    t = leg.terms(q, v)
    force = task_gain("kp", kp) @ (foot_ref.position - t.foot)
    force = force + task_gain("kv", kv) @ (foot_ref.velocity - t.foot_velocity)
    tau = t.jacobian.T @ force
    return frozen(tau + t.gravity if gravity else tau)


@dataclass(frozen=True, slots=True)
class RateCommand:
    """Resolved motion rate output: joint velocities to command, and the singularity flag."""

    joint_velocity: FloatArray
    """qd_cmd = J^-1 (xd_d + K (x_d - x))."""
    near_singular: bool
    """The damped inverse was used near the straight leg."""


def resolved_rate(
    leg: StandLeg, gain_per_s: npt.ArrayLike, foot_ref: TrajectorySample, q: npt.ArrayLike
) -> RateCommand:
    """Resolved motion rate control (RMRC): joint velocity from the foot velocity wanted."""
    inv = damped_inverse(leg, q)
    xd = foot_ref.velocity + task_gain("gain", gain_per_s) @ (foot_ref.position - leg.foot(q))
    return RateCommand(frozen(inv.inverse @ xd), inv.near_singular)


def resolved_acceleration(
    leg: StandLeg,
    kp: npt.ArrayLike,
    kv: npt.ArrayLike,
    foot_ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """Resolved acceleration control: qdd = J^-1 (xdd_d + Kv e_dot + Kp e - Jdot qd), then
    computed torque tau = M qdd + C qd + g + F (the model-based part of fig. 5)."""
    t = leg.terms(q, v)
    e = foot_ref.position - t.foot
    ed = foot_ref.velocity - t.foot_velocity
    xdd = foot_ref.acceleration + task_gain("kv", kv) @ ed + task_gain("kp", kp) @ e
    qdd = damped_inverse(leg, q, jacobian=t.jacobian).inverse @ (xdd - t.jdot_v)
    # M qdd + C v + g + F from the same pass (what RNEA with this qdd gives, plus friction).
    return frozen(t.mass_matrix @ qdd + t.coriolis_v + t.gravity + t.friction)


@dataclass(frozen=True, slots=True)
class OperationalSpace:
    """Foot dynamics F = M_x xdd + V_x + G_x, with tau = J^T F."""

    mass_matrix: FloatArray
    """M_x = (J M^-1 J^T)^-1 [kg], symmetric positive definite away from the singularity."""
    velocity_forces: FloatArray
    """V_x = J^-T (C qd + F(qd)) - M_x Jdot qd [N] (joint friction included)."""
    gravity: FloatArray
    """G_x = J^-T g [N]."""
    jacobian: FloatArray
    """J used."""
    near_singular: bool
    """Near the straight leg: M_x grows without bound along the leg; refused unless damped."""
    foot: FloatArray
    """Foot centre (x, z) at q (the terms were computed there anyway)."""
    foot_velocity: FloatArray
    """J qd."""


def operational_space(
    leg: StandLeg, q: npt.ArrayLike, v: npt.ArrayLike, terms: LegTerms | None = None
) -> OperationalSpace:
    """M_x, V_x, G_x at (q, v) (notes: M_x = J^-T M J^-1 = (J M^-1 J^T)^-1).

    Near the straight leg J^-T is the damped inverse's transpose and the flag is set.
    ``terms``: ``leg.terms(q, v)`` when the caller has them already.
    """
    t = leg.terms(q, v) if terms is None else terms
    inv = damped_inverse(leg, q, jacobian=t.jacobian)
    lam_inv = t.jacobian @ inverse2(t.mass_matrix) @ t.jacobian.T
    if inv.near_singular:
        lam_inv = lam_inv + inv.damping_m2 * np.eye(2)
    m_x = inverse2(lam_inv)
    m_x = 0.5 * (m_x + m_x.T)  # symmetric by construction; remove round-off asymmetry
    jinv_t = inv.inverse.T
    v_x = jinv_t @ (t.coriolis_v + t.friction) - m_x @ t.jdot_v
    return OperationalSpace(
        frozen(m_x),
        frozen(v_x),
        frozen(jinv_t @ t.gravity),
        t.jacobian,
        inv.near_singular,
        t.foot,
        t.foot_velocity,
    )


def operational_space_control(
    leg: StandLeg,
    kp: npt.ArrayLike,
    kv: npt.ArrayLike,
    foot_ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """Cartesian model-based control (fig. 10.14): F = M_x (xdd_d + Kv e_dot + Kp e) + V_x
    + G_x, tau = J^T F."""
    ops = operational_space(leg, q, v)
    e = foot_ref.position - ops.foot
    ed = foot_ref.velocity - ops.foot_velocity
    xdd = foot_ref.acceleration + task_gain("kv", kv) @ ed + task_gain("kp", kp) @ e
    force = ops.mass_matrix @ xdd + ops.velocity_forces + ops.gravity
    return frozen(ops.jacobian.T @ force)
