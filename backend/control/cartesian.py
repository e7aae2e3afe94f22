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

from backend.control import mat2
from backend.control.errors import ControlError
from backend.control.joint import PdGains
from backend.control.leg import FloatArray, LegTerms, StandLeg, frozen
from backend.control.mat2 import Mat2, Vec2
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


def _damped(j: Mat2, manipulability: float, strict: bool) -> tuple[Mat2, float, bool]:
    """(inverse, lambda^2, near singular) of J at this manipulability (see damped_inverse)."""
    near = manipulability < SINGULAR_MANIPULABILITY
    if not near:
        return mat2.inverse(j), 0.0, False
    if strict:
        raise ControlError(
            f"foot Jacobian near singular (leg almost straight): manipulability "
            f"{manipulability:.3g} < {SINGULAR_MANIPULABILITY}"
        )
    damping = MAX_DAMPING_M2 * (1.0 - manipulability / SINGULAR_MANIPULABILITY) ** 2
    (a, b), (c, d) = mat2.mul_t(j, j)
    return (
        mat2.mul(mat2.transpose(j), mat2.inverse(((a + damping, b), (c, d + damping)))),
        damping,
        True,
    )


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
    inv, damping, near = _damped(mat2.m2(jac), w, strict)
    return JacobianInverse(mat2.mat_array(inv), damping, w, near)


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
    inv = _inverse(leg, q, t)[0]
    dq = mat2.apply(inv, _error(foot_ref.position, t.floats.foot))
    return _joint_servo(joint_gains, t, dq, mat2.apply(inv, mat2.v2(foot_ref.velocity)), v)


def _joint_servo(
    gains: PdGains,
    t: LegTerms,
    dq: Vec2,
    qd_cmd: Vec2,
    v: npt.ArrayLike,
    feedforward: Vec2 = (0.0, 0.0),
) -> FloatArray:
    """Kp dq + Kv (qd_cmd - qd) + g(q) + feedforward: the joint servo under the
    inverse-Jacobian and resolved-rate schemes."""
    (kp0, kp1), (kv0, kv1) = gains.kp.tolist(), gains.kv.tolist()
    (v0, v1), (g0, g1) = np.asarray(v, dtype=np.float64).tolist(), t.floats.gravity
    return mat2.vec_array(
        (
            kp0 * dq[0] + kv0 * (qd_cmd[0] - v0) + g0 + feedforward[0],
            kp1 * dq[1] + kv1 * (qd_cmd[1] - v1) + g1 + feedforward[1],
        )
    )


def _inverse(leg: StandLeg, q: npt.ArrayLike, t: LegTerms) -> tuple[Mat2, float, bool]:
    """The (damped) inverse of the terms' J, the damping and the singularity flag: the
    Jacobian set-up every Cartesian law shares."""
    j = t.floats.jacobian
    return _damped(j, leg.manipulability_of(j), False)


def _task_pd(kp: npt.ArrayLike, kv: npt.ArrayLike, foot_ref: TrajectorySample, t: LegTerms) -> Vec2:
    """Kp (x_d - x) + Kv (xd_d - xd) of the foot, gains as ``task_gain`` takes them."""
    return _pd_force(
        mat2.m2(task_gain("kp", kp)),
        mat2.m2(task_gain("kv", kv)),
        _error(foot_ref.position, t.floats.foot),
        _error(foot_ref.velocity, t.floats.foot_velocity),
    )


def _error(wanted: FloatArray, actual: Vec2) -> Vec2:
    """wanted - actual, as floats."""
    (a, b), (c, d) = wanted.tolist(), actual
    return a - c, b - d


def _pd_force(kp: Mat2, kv: Mat2, e: Vec2, ed: Vec2) -> Vec2:
    """Kp e + Kv e_dot."""
    p, d = mat2.apply(kp, e), mat2.apply(kv, ed)
    return p[0] + d[0], p[1] + d[1]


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
    tau = mat2.apply_t(t.floats.jacobian, _task_pd(kp, kv, foot_ref, t))
    if gravity:
        g0, g1 = t.floats.gravity
        tau = (tau[0] + g0, tau[1] + g1)
    return mat2.vec_array(tau)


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
    qd = mat2.apply(mat2.m2(inv.inverse), _rate(gain_per_s, foot_ref, mat2.v2(leg.foot(q))))
    return RateCommand(mat2.vec_array(qd), inv.near_singular)


def _rate(gain_per_s: npt.ArrayLike, foot_ref: TrajectorySample, foot: Vec2) -> Vec2:
    """xd_d + K (x_d - x): the foot velocity RMRC resolves."""
    k = mat2.apply(mat2.m2(task_gain("gain", gain_per_s)), _error(foot_ref.position, foot))
    vx, vz = foot_ref.velocity.tolist()
    return vx + k[0], vz + k[1]


def resolved_rate_control(
    leg: StandLeg,
    gain_per_s: npt.ArrayLike,
    joint_gains: PdGains,
    foot_ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    q_command: npt.ArrayLike,
) -> tuple[FloatArray, RateCommand]:
    """RMRC on a torque-driven leg: the rates ``resolved_rate`` gives feed a joint rate servo.

    A rate-commanded joint (Whitney's scheme) follows qd_cmd with its own servo; here that
    servo is tau = Kv (qd_cmd - qd) + Kp (q_cmd - q) + g(q) + b qd_cmd, where ``q_command`` is
    the integral of the past rate commands (the caller keeps it: a rate servo that loses no
    ground). Returns the torque and the rate command (its ``joint_velocity`` integrates into
    the next ``q_command``).
    """
    t = leg.terms(q, v)
    inv, _, near = _inverse(leg, q, t)
    qd_cmd = mat2.apply(inv, _rate(gain_per_s, foot_ref, t.floats.foot))
    (c0, c1) = np.asarray(q_command, dtype=np.float64).tolist()
    (q0, q1) = np.asarray(q, dtype=np.float64).tolist()
    b0, b1 = leg.damping.tolist()
    tau = _joint_servo(
        joint_gains, t, (c0 - q0, c1 - q1), qd_cmd, v, (b0 * qd_cmd[0], b1 * qd_cmd[1])
    )
    return tau, RateCommand(mat2.vec_array(qd_cmd), near)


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
    pd = _task_pd(kp, kv, foot_ref, t)
    (a0, a1), (jd0, jd1) = foot_ref.acceleration.tolist(), t.floats.jdot_v
    inv = _inverse(leg, q, t)[0]
    qdd = mat2.apply(inv, (a0 + pd[0] - jd0, a1 + pd[1] - jd1))
    # M qdd + C v + g + F from the same pass (what RNEA with this qdd gives, plus friction).
    mq = mat2.apply(t.floats.mass_matrix, qdd)
    (c0, c1), (g0, g1), (f0, f1) = t.floats.coriolis_v, t.floats.gravity, t.floats.friction
    return mat2.vec_array((mq[0] + c0 + g0 + f0, mq[1] + c1 + g1 + f1))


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
    m_x, v_x, g_x, near = operational_terms(leg, q, t)
    buf = mat2.array(m_x, v_x, g_x)
    return OperationalSpace(
        buf[0:4].reshape(2, 2), buf[4:6], buf[6:8], t.jacobian, near, t.foot, t.foot_velocity
    )


def operational_terms(
    leg: StandLeg, q: npt.ArrayLike, t: LegTerms
) -> tuple[Mat2, Vec2, Vec2, bool]:
    """(M_x, V_x, G_x, near singular) from the terms, as floats: ``operational_space`` for
    the laws that go on computing with them."""
    j = t.floats.jacobian
    inv, damping, near = _inverse(leg, q, t)
    (a, b), (c, d) = mat2.mul_t(mat2.mul(j, mat2.inverse(t.floats.mass_matrix)), j)
    m_x = mat2.inverse(((a + damping, b), (c, d + damping)))
    off = 0.5 * (m_x[0][1] + m_x[1][0])  # symmetric by construction; drop round-off asymmetry
    m_x = (m_x[0][0], off), (off, m_x[1][1])
    (c0, c1), (f0, f1) = t.floats.coriolis_v, t.floats.friction
    cf = mat2.apply_t(inv, (c0 + f0, c1 + f1))  # J^-T (C v + F)
    mj = mat2.apply(m_x, t.floats.jdot_v)
    g_x = mat2.apply_t(inv, t.floats.gravity)
    return m_x, (cf[0] - mj[0], cf[1] - mj[1]), g_x, near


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
    t = leg.terms(q, v)
    m_x, v_x, g_x, _ = operational_terms(leg, q, t)
    pd = _task_pd(kp, kv, foot_ref, t)
    a0, a1 = foot_ref.acceleration.tolist()
    f = mat2.apply(m_x, (a0 + pd[0], a1 + pd[1]))
    force = (f[0] + v_x[0] + g_x[0], f[1] + v_x[1] + g_x[1])
    return mat2.vec_array(mat2.apply_t(t.floats.jacobian, force))
