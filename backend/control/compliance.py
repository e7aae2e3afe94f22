"""Compliance and force control of the foot: active stiffness, impedance, explicit force
control against the force plate, and hybrid position/force control.

Force convention: ``contact_force`` is what the environment exerts on the foot, world (x, z)
(``JimiPlant.foot_contact_force_world`` rows x and z); the plate pushing up is +z. The leg's
dynamics are M qdd + C qd + g = tau + J^T f_contact; every law returns tau = J^T F.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from backend.control import mat2
from backend.control.cartesian import operational_terms, task_gain
from backend.control.errors import ControlError
from backend.control.leg import FloatArray, LegTerms, StandLeg, frozen
from backend.control.mat2 import Mat2, Vec2
from backend.control.trajectory import TrajectorySample
from drivers.frozen import quick_constructor


def contact_jacobian(
    leg: StandLeg,
    q: npt.ArrayLike,
    offset_m: npt.ArrayLike,
    jacobian: FloatArray | None = None,
) -> FloatArray:
    """Jacobian of the shank point at ``offset_m`` (world x, z) from the foot centre.

    A contact force acts where the sphere touches (``(0, -foot radius)`` on a flat plate),
    not at its centre: a tangential force there also twists the shank, whose angular
    velocity about +y is qd_hip + qd_knee; v_point = v_centre + w x d. ``jacobian``: the
    foot centre's J(q), if already known.
    """
    jac = leg.jacobian(q) if jacobian is None else jacobian
    return mat2.mat_array(contact_jacobian2(mat2.m2(jac), contact_offset(offset_m)))


def contact_offset(offset_m: npt.ArrayLike) -> Vec2:
    """A contact offset (x, z) from the foot centre as floats; ControlError if not 2 finite
    numbers."""
    if isinstance(offset_m, tuple) and len(offset_m) == 2:
        x, z = offset_m
        # The laws pass their offset as a tuple of floats every tick: check it without numpy.
        if type(x) is float and type(z) is float and math.isfinite(x) and math.isfinite(z):
            return x, z
    wrong = f"contact offset must be 2 finite numbers (x, z), got {offset_m!r}"
    try:
        d = np.asarray(offset_m)
    except (TypeError, ValueError) as err:  # ragged or unconvertible sequences
        raise ControlError(wrong) from err
    # Numbers only: a dtype=float64 conversion would read "0.1" as 0.1.
    if d.shape != (2,) or d.dtype.kind not in "iuf" or not np.isfinite(d).all():
        raise ControlError(wrong)
    x, z = d.astype(np.float64).tolist()
    return x, z


def contact_jacobian2(jacobian: Mat2, offset: Vec2) -> Mat2:
    """``contact_jacobian`` on floats: J + [[dz, dz], [-dx, -dx]]."""
    (a, b), (c, d) = jacobian
    dx, dz = offset
    return (a + dz, b + dz), (c - dx, d - dx)


def contact_force_map(contact_jacobian: Mat2) -> Mat2:
    """A = J_c^-T: joint torques not balanced by the leg (b - tau_e) to the contact force."""
    return mat2.inverse(mat2.transpose(contact_jacobian))


def stiffness_control(
    leg: StandLeg,
    stiffness: npt.ArrayLike,
    damping: npt.ArrayLike,
    foot_target: npt.ArrayLike,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    *,
    gravity: bool = True,
) -> FloatArray:
    """Active stiffness: tau = -J^T (K_p dx + K_d xd) (+ g(q)), dx = x - x_d.

    The foot then behaves as a spring of stiffness K_p about the target: a steady external
    force f displaces it by K_p^-1 f.
    """
    t = leg.terms(q, v)
    (x0, x1), (t0, t1) = t.floats.foot, np.asarray(foot_target, dtype=np.float64).tolist()
    k = mat2.apply(mat2.m2(task_gain("stiffness", stiffness)), (x0 - t0, x1 - t1))
    d = mat2.apply(mat2.m2(task_gain("damping", damping)), t.floats.foot_velocity)
    tau = mat2.apply_t(t.floats.jacobian, (-k[0] - d[0], -k[1] - d[1]))
    if gravity:
        g0, g1 = t.floats.gravity
        tau = (tau[0] + g0, tau[1] + g1)
    return mat2.vec_array(tau)


@dataclass(frozen=True, slots=True)
class Impedance:
    """Desired foot impedance M_d e'' + B_d e' + K_d e = f_contact, e = x - x_d.

    ``mass``, ``damping`` and ``stiffness`` take scalars, diagonals or full matrices (made
    2 x 2 read-only arrays); the float copies follow from them in ``__post_init__``, so a
    ``dataclasses.replace`` recomputes them too.
    """

    mass: FloatArray
    """M_d, 2 x 2 [kg]; must be invertible."""
    damping: FloatArray
    """B_d, 2 x 2 [N s/m]."""
    stiffness: FloatArray
    """K_d, 2 x 2 [N/m]."""
    mass_inverse: Mat2 = field(init=False)
    """M_d^-1 (computed once: the law divides by M_d every tick)."""
    damping2: Mat2 = field(init=False)
    """B_d as floats (the law's arithmetic, converted once)."""
    stiffness2: Mat2 = field(init=False)
    """K_d as floats."""

    def __post_init__(self) -> None:
        m = task_gain("mass", self.mass)
        if abs(float(np.linalg.det(m))) < 1e-12:
            raise ControlError(f"desired mass M_d must be invertible, got {m.tolist()}")
        b, k = task_gain("damping", self.damping), task_gain("stiffness", self.stiffness)
        # Frozen: the fields derived here are set the way dataclasses' own __init__ does.
        for name, value in (
            ("mass", m),
            ("damping", b),
            ("stiffness", k),
            ("mass_inverse", mat2.inverse(mat2.m2(m))),
            ("damping2", mat2.m2(b)),
            ("stiffness2", mat2.m2(k)),
        ):
            object.__setattr__(self, name, value)

    @classmethod
    def make(
        cls, mass: npt.ArrayLike, damping: npt.ArrayLike, stiffness: npt.ArrayLike
    ) -> Impedance:
        """Scalars, diagonals or full matrices; M_d must be invertible."""
        return cls(
            task_gain("mass", mass),
            task_gain("damping", damping),
            task_gain("stiffness", stiffness),
        )


def impedance_control(
    leg: StandLeg,
    impedance: Impedance,
    foot_ref: TrajectorySample,
    contact_force: npt.ArrayLike,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    terms: LegTerms | None = None,
) -> FloatArray:
    """Impedance control with the measured contact force and the operational-space model.

    xdd = xdd_d + M_d^-1 (f - B_d e' - K_d e); F = M_x xdd + V_x + G_x - f; tau = J^T F, so
    the closed loop is the desired impedance when the model is exact (``terms``:
    ``leg.terms(q, v)`` when the caller has them already).
    """
    f0, f1 = mat2.as_vec2(contact_force, "contact force")
    t = leg.terms(q, v) if terms is None else terms
    m_x, v_x, g_x, _ = operational_terms(leg, q, t)
    (x0, x1), (r0, r1) = t.floats.foot, foot_ref.position.tolist()
    (u0, u1), (w0, w1) = t.floats.foot_velocity, foot_ref.velocity.tolist()
    b = mat2.apply(impedance.damping2, (u0 - w0, u1 - w1))
    k = mat2.apply(impedance.stiffness2, (x0 - r0, x1 - r1))
    acc = mat2.apply(impedance.mass_inverse, (f0 - b[0] - k[0], f1 - b[1] - k[1]))
    a0, a1 = foot_ref.acceleration.tolist()
    mf = mat2.apply(m_x, (a0 + acc[0], a1 + acc[1]))
    force = (mf[0] + v_x[0] + g_x[0] - f0, mf[1] + v_x[1] + g_x[1] - f1)
    return mat2.vec_array(mat2.apply_t(t.floats.jacobian, force))


@dataclass(frozen=True, slots=True)
class ForceGains:
    """Explicit force loop (notes eq. 11.10 and fig. 11.7) along one direction.

    Actuator force F = -(f_d + (m / k_e) (kp e_f + ki int e_f)) - m kv xd, with e_f = f_d - f,
    f the environment's force on the foot, m the foot's effective mass along the direction
    and k_e the estimated environment stiffness: the error then obeys
    e_f'' + kv e_f' + kp e_f = 0 (plus the integral), whatever k_e is.
    """

    kp_per_s2: float
    """Force error gain (the square of the force loop's natural frequency)."""
    ki_per_s3: float
    """Integral of the force error: removes the steady error of disturbances and model errors."""
    kv_per_s: float
    """Velocity damping (twice the natural frequency for critical damping)."""
    integral_limit_ns: float = 50.0
    """Anti-windup: |int e_f| is clamped to this [N s]."""

    def __post_init__(self) -> None:
        for name in ("kp_per_s2", "ki_per_s3", "kv_per_s", "integral_limit_ns"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ControlError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class StiffnessEstimate:
    """Online recursive least squares of the environment stiffness k_e from df = -k_e dx."""

    stiffness_n_per_m: float
    """Current estimate k_e."""
    covariance: float = 1e10
    """RLS covariance of the estimate [(N/m)^2 / m^2 scale]."""
    last_force_n: float | None = None
    """Force at the previous update (None before the first)."""
    last_position_m: float | None = None
    """Position along the direction at the previous update."""
    forgetting: float = 0.995
    """RLS forgetting factor: older increments count less (contact stiffness varies)."""
    min_step_m: float = 1e-6
    """Position increments smaller than this carry too little information to update on."""
    bounds_n_per_m: tuple[float, float] = (1e3, 1e8)
    """The estimate is clamped here: it divides the force gain."""

    def update(self, force_n: float, position_m: float) -> StiffnessEstimate:
        """One RLS step on the increment since the previous call (returns the new estimate)."""
        if self.last_force_n is None or self.last_position_m is None:
            return self._next(self.stiffness_n_per_m, self.covariance, force_n, position_m)
        phi = -(position_m - self.last_position_m)
        k, p = self.stiffness_n_per_m, self.covariance
        if abs(phi) >= self.min_step_m:
            y = force_n - self.last_force_n
            gain = p * phi / (self.forgetting + phi * p * phi)
            k = k + gain * (y - phi * k)
            p = (p - gain * phi * p) / self.forgetting
            lo, hi = self.bounds_n_per_m
            k = min(max(k, lo), hi)
        return self._next(k, p, force_n, position_m)

    def _next(self, k: float, p: float, force_n: float, position_m: float) -> StiffnessEstimate:
        # The constructor, not dataclasses.replace: this runs every tick on each force axis.
        return _stiffness_estimate(
            k, p, force_n, position_m, self.forgetting, self.min_step_m, self.bounds_n_per_m
        )


#: Made on every tick per force axis (plain stores, not object.__setattr__ per field).
_stiffness_estimate = quick_constructor(StiffnessEstimate)


@dataclass(frozen=True, slots=True)
class ForceState:
    """Memory of the explicit force loop(s): force-error integral and stiffness estimates."""

    integral_ns: FloatArray
    """int e_f dt per constraint direction [N s]."""
    estimates: tuple[StiffnessEstimate, ...]
    """k_e per constraint direction."""

    @classmethod
    def start(cls, stiffness_guess_n_per_m: float = 1e5) -> ForceState:
        """Zero integral, both directions estimated from the same first guess."""
        est = StiffnessEstimate(stiffness_guess_n_per_m)
        return cls(frozen(np.zeros(2)), (est, est))


@dataclass(frozen=True, slots=True)
class ConstraintFrame:
    """The task's constraint frame {C} in the leg plane and which axes are position-controlled.

    ``selection`` is S (diagonal, 1 = position-controlled axis); S' = I - S are the force
    axes. ``rotation`` maps C-frame vectors to world (x, z).
    """

    rotation: FloatArray
    """World-from-constraint rotation, 2 x 2."""
    selection: FloatArray
    """S, diagonal 0/1, 2 x 2."""
    force_selection: FloatArray
    """S' = I - S."""
    rotation2: Mat2
    """``rotation`` as floats (the tick's arithmetic)."""
    position_axes: tuple[bool, bool]
    """The diagonal of S."""
    aligned: bool
    """{C} is world (x, z) itself (angle 0): the tick skips the rotations."""

    @classmethod
    def make(cls, angle_rad: float, position_axes: tuple[bool, bool]) -> ConstraintFrame:
        """{C} rotated by ``angle_rad`` from world (x, z); ``position_axes`` the diagonal of S."""
        if not math.isfinite(angle_rad):
            raise ControlError(f"angle_rad must be finite, got {angle_rad!r}")
        axes = (bool(position_axes[0]), bool(position_axes[1]))
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        sel = np.diag([1.0 if a else 0.0 for a in axes])
        rot: Mat2 = ((c, -s), (s, c))
        return cls(frozen(rot), frozen(sel), frozen(np.eye(2) - sel), rot, axes, angle_rad == 0.0)


@dataclass(frozen=True, slots=True)
class HybridGains:
    """Gains of the hybrid controller: a position PD and an explicit force loop."""

    kp_per_s2: FloatArray
    """Position gains along the C axes (square of the natural frequency)."""
    kv_per_s: FloatArray
    """Velocity gains along the C axes."""
    force: ForceGains
    """Force loop along the force axes."""


@dataclass(frozen=True, slots=True)
class HybridOutput:
    """One hybrid control step."""

    tau_nm: FloatArray
    """Joint torques (hip, knee)."""
    state: ForceState
    """Force loop memory for the next step."""
    force_error_n: FloatArray
    """f_d - f along the C axes (zero on position axes)."""


#: Speed over which the modelled friction rises to its full value [m/s]: a smooth sign, so
#: that the feed-forward ramps in over the first ~0.1 s of a quintic start (the springs' lag
#: is ~12 ms) instead of stepping.
SLIDE_SPEED_M_S = 0.02


def friction_coefficient(value: float, name: str = "friction coefficient") -> float:
    """``value`` checked as a Coulomb coefficient mu (the one place that says what is allowed).

    ControlError naming ``name`` unless it is a finite number >= 0.
    """
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
        raise ControlError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def coulomb_force(
    coefficient: float, normal_n: float, speed_m_s: float, slide_speed_m_s: float = SLIDE_SPEED_M_S
) -> float:
    """Friction along one axis on a foot sliding at ``speed_m_s``: -mu N tanh(v / v_s).

    The tanh is a sign smoothed over ``slide_speed_m_s``; no push (N <= 0), no friction.
    """
    return -coefficient * max(normal_n, 0.0) * math.tanh(speed_m_s / slide_speed_m_s)


def coulomb_friction(
    coefficient: float,
    normal_n: float,
    velocity: npt.ArrayLike,
    slide_speed_m_s: float = SLIDE_SPEED_M_S,
) -> FloatArray:
    """``coulomb_force`` on every axis of ``velocity`` (in its frame).

    ControlError for a negative or non-finite coefficient or slide speed.
    """
    friction_coefficient(coefficient)
    if not (math.isfinite(slide_speed_m_s) and slide_speed_m_s > 0.0):
        raise ControlError(f"slide speed must be a finite number > 0, got {slide_speed_m_s!r}")
    v = np.asarray(velocity, dtype=np.float64).ravel().tolist()
    return frozen([coulomb_force(coefficient, normal_n, x, slide_speed_m_s) for x in v])


def hybrid_control(
    leg: StandLeg,
    gains: HybridGains,
    frame: ConstraintFrame,
    foot_ref: TrajectorySample,
    desired_force_c: npt.ArrayLike,
    contact_force: npt.ArrayLike,
    state: ForceState,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    dt_s: float,
    *,
    contact_cancel_gain: float = 1.0,
    contact_offset_m: npt.ArrayLike = (0.0, 0.0),
    terms: LegTerms | None = None,
    friction: float | None = None,
) -> HybridOutput:
    """Hybrid position/force control (notes fig. 11.12) in the constraint frame.

    Position axes (S): a = S (xdd_d + Kv e' + Kp e) through M_x. Force axes (S'): the explicit
    force loop of ``ForceGains``, with the desired force fed forward and k_e estimated online.
    F = R (M_c a + S' F_f) + V_x + G_x, tau = J^T F; ``desired_force_c`` is the environment's
    force on the foot wanted along the C axes (only its S' entries are used).

    Along the position axes the measured contact force (friction) is cancelled, scaled by
    ``contact_cancel_gain`` (0 turns it off), through the Jacobian of the contact point
    ``contact_offset_m`` from the foot centre (``(0, -foot radius)`` on the plate): the notes'
    scheme assumes the natural constraint f = 0 there (``terms``: ``leg.terms(q, v)`` if the
    caller has them). Cancelling the *measured* force holds for a foot that keeps sliding; from
    rest it is a loop of gain one (a sticking foot's friction is whatever the leg pushes with),
    so the push only grows at the pace of the springs' lag and the foot sticks, then jumps.

    ``friction`` (the plate's Coulomb coefficient mu) replaces that cancellation with a model
    of the friction: ``coulomb_force`` of the desired normal force along the reference's
    velocity, fed forward where it acts. It never depends on what the foot does, so it cannot
    wind up, and it is smooth because the reference is.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ControlError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    if friction is not None:
        friction_coefficient(friction)
    # On floats, axis by axis (2 x 2 numpy costs more in call overhead than in arithmetic);
    # in a world-aligned frame (both of the stand's tasks) the rotations are skipped.
    rot, axes, aligned = frame.rotation2, frame.position_axes, frame.aligned
    t = leg.terms(q, v) if terms is None else terms
    tf = t.floats
    m_x, v_x, g_x, _ = operational_terms(leg, q, t)
    p_ref, v_ref = foot_ref.position.tolist(), foot_ref.velocity.tolist()
    a_ref = foot_ref.acceleration.tolist()
    f_in = mat2.as_vec2(contact_force, "contact force")
    if aligned:
        x_c, xd_c, m_c, f_c = tf.foot, tf.foot_velocity, m_x, f_in
        p_c, v_c, a_c = p_ref, v_ref, a_ref
    else:
        x_c, xd_c = mat2.apply_t(rot, tf.foot), mat2.apply_t(rot, tf.foot_velocity)
        m_c = mat2.mul(mat2.transpose(rot), mat2.mul(m_x, rot))
        p_c, v_c = mat2.apply_t(rot, (p_ref[0], p_ref[1])), mat2.apply_t(rot, (v_ref[0], v_ref[1]))
        a_c, f_c = mat2.apply_t(rot, (a_ref[0], a_ref[1])), mat2.apply_t(rot, f_in)
    wanted = mat2.as_vec2(desired_force_c, "desired force")
    kp, kv, g = gains.kp_per_s2.tolist(), gains.kv_per_s.tolist(), gains.force
    lim = g.integral_limit_ns
    normal_n = sum(max(wanted[j], 0.0) for j in (0, 1) if not axes[j])
    acc, f_axis, cancel, e_f = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
    estimates = list(state.estimates)
    integral = [min(max(x, -lim), lim) for x in state.integral_ns.tolist()]
    for j in (0, 1):
        if axes[j]:
            # Position law along S.
            acc[j] = a_c[j] + kv[j] * (v_c[j] - xd_c[j]) + kp[j] * (p_c[j] - x_c[j])
            # The contact force along a position axis: cancelled as measured, or its friction
            # model fed forward (both where it acts, through the contact point's Jacobian).
            if friction is None:
                cancel[j] = -contact_cancel_gain * f_c[j]
            else:
                # The normal force wanted, not the measured one: a measured normal in this
                # term closes a second loop (more push, more normal) that ran away to 3 x 40 N.
                cancel[j] = -coulomb_force(friction, normal_n, v_c[j])
        else:
            # Force law along S'.
            e_f[j] = wanted[j] - f_c[j]
            integral[j] = min(max(integral[j] + e_f[j] * dt_s, -lim), lim)
            estimates[j] = estimates[j].update(f_c[j], x_c[j])
            m_axis = m_c[j][j]
            push = wanted[j] + (m_axis / estimates[j].stiffness_n_per_m) * (
                g.kp_per_s2 * e_f[j] + g.ki_per_s3 * integral[j]
            )
            f_axis[j] = -push - m_axis * g.kv_per_s * xd_c[j]
    ma = mat2.apply(m_c, (acc[0], acc[1]))
    f_c_sum = (ma[0] + f_axis[0], ma[1] + f_axis[1])
    f_world = f_c_sum if aligned else mat2.apply(rot, f_c_sum)
    force = (f_world[0] + v_x[0] + g_x[0], f_world[1] + v_x[1] + g_x[1])
    jac = tf.jacobian
    tau = mat2.apply_t(jac, force)
    if cancel[0] or cancel[1]:
        offset = contact_offset(contact_offset_m)
        c_world = (cancel[0], cancel[1]) if aligned else mat2.apply(rot, (cancel[0], cancel[1]))
        tau_c = mat2.apply_t(contact_jacobian2(jac, offset), c_world)
        tau = (tau[0] + tau_c[0], tau[1] + tau_c[1])
    buf = mat2.array(tau, (integral[0], integral[1]), (e_f[0], e_f[1]))
    return HybridOutput(buf[0:2], ForceState(buf[2:4], (estimates[0], estimates[1])), buf[4:6])


#: How far the knee's torque command leads its spring: its torque error is added once more.
SPRING_LEAD_GAIN = 1.0


def spring_lag_compensation(
    tau_nm: Vec2,
    spring_torque_nm: Vec2,
    contact_jacobian: Mat2,
    lead_gain: float = SPRING_LEAD_GAIN,
) -> Vec2:
    """(hip, knee) torques that keep the plate's normal force through the springs' lag.

    Quasi-statically the plate pushes f = J_c^-T (b - tau_e) (b = g + C qd + F; row 1 is the
    normal, world z), so a spring behind its command moves the normal force as much as the
    command. The hip is the slow one on a scrape: at mu 1 it must wind 20 Nm more into its
    spring within 0.1 s, about 0.7 rad of deflection, 12 rad of rotor, which the rotor's speed
    covers in 0.14 s; the knee's change is small. So the knee is given the hip's pending share
    of the normal force, (A_z,hip / A_z,knee) (tau_hip - tau_e,hip) with A = J_c^-T, and its
    own lag is led by ``lead_gain`` times its torque error. Where the knee has no hold on the
    normal force (A_z,knee near 0) the torques are left as they are.
    """
    a = contact_force_map(contact_jacobian)
    return spring_lag_compensation_a(tau_nm, spring_torque_nm, a, lead_gain)


def spring_lag_compensation_a(
    tau_nm: Vec2,
    spring_torque_nm: Vec2,
    contact_force_map_a: Mat2,
    lead_gain: float = SPRING_LEAD_GAIN,
) -> Vec2:
    """``spring_lag_compensation`` from A = J_c^-T (``contact_force_map``), for a caller that
    has A already (the fused tick shares it with the contact force estimate)."""
    (h, k), (e_h, e_k) = tau_nm, spring_torque_nm
    (_, _), (a_zh, a_zk) = contact_force_map_a
    if abs(a_zk) < 1e-6 * (abs(a_zh) + 1.0):
        return tau_nm
    knee = k + (a_zh / a_zk) * (h - e_h)
    return h, knee + lead_gain * (knee - e_k)


def explicit_force_control(
    leg: StandLeg,
    gains: ForceGains,
    desired_force: npt.ArrayLike,
    contact_force: npt.ArrayLike,
    state: ForceState,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
    dt_s: float,
    terms: LegTerms | None = None,
) -> HybridOutput:
    """Explicit force control of the whole foot force (both axes force-controlled, S = 0).

    ``terms``: ``leg.terms(q, v)`` when the caller has them already.
    """
    foot = leg.foot(q) if terms is None else terms.foot
    ref = TrajectorySample(0.0, foot, _ZERO, _ZERO)
    return hybrid_control(
        leg,
        HybridGains(_ZERO, _ZERO, gains),
        _ALL_FORCE,
        ref,
        desired_force,
        contact_force,
        state,
        q,
        v,
        dt_s,
        terms=terms,
    )


#: Both axes force-controlled, world-aligned (explicit force control's frame); zero gains.
_ALL_FORCE = ConstraintFrame.make(0.0, (False, False))
_ZERO = frozen(np.zeros(2))
