"""Compliance and force control of the foot: active stiffness, impedance, explicit force
control against the force plate, and hybrid position/force control.

Force convention: ``contact_force`` is what the environment exerts on the foot, world (x, z)
(``JimiPlant.foot_contact_force_world`` rows x and z); the plate pushing up is +z. The leg's
dynamics are M qdd + C qd + g = tau + J^T f_contact; every law returns tau = J^T F.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from backend.control.cartesian import operational_space, task_gain
from backend.control.errors import ControlError
from backend.control.leg import FloatArray, LegTerms, StandLeg, frozen
from backend.control.trajectory import TrajectorySample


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
    d = np.asarray(offset_m, dtype=np.float64)
    if d.shape != (2,) or not np.isfinite(d).all():
        raise ControlError(f"contact offset must be 2 finite numbers (x, z), got {offset_m!r}")
    jac = leg.jacobian(q) if jacobian is None else jacobian
    return frozen(jac + np.array([[d[1], d[1]], [-d[0], -d[0]]]))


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
    dx = t.foot - np.asarray(foot_target, dtype=np.float64)
    force = (
        -task_gain("stiffness", stiffness) @ dx - task_gain("damping", damping) @ t.foot_velocity
    )
    tau = t.jacobian.T @ force
    return frozen(tau + t.gravity if gravity else tau)


@dataclass(frozen=True, slots=True)
class Impedance:
    """Desired foot impedance M_d e'' + B_d e' + K_d e = f_contact, e = x - x_d."""

    mass: FloatArray
    """M_d, 2 x 2 [kg]."""
    damping: FloatArray
    """B_d, 2 x 2 [N s/m]."""
    stiffness: FloatArray
    """K_d, 2 x 2 [N/m]."""

    @classmethod
    def make(
        cls, mass: npt.ArrayLike, damping: npt.ArrayLike, stiffness: npt.ArrayLike
    ) -> Impedance:
        """Scalars, diagonals or full matrices; M_d must be invertible."""
        m = task_gain("mass", mass)
        if abs(float(np.linalg.det(m))) < 1e-12:
            raise ControlError(f"desired mass M_d must be invertible, got {m.tolist()}")
        return cls(m, task_gain("damping", damping), task_gain("stiffness", stiffness))


def impedance_control(
    leg: StandLeg,
    impedance: Impedance,
    foot_ref: TrajectorySample,
    contact_force: npt.ArrayLike,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """Impedance control with the measured contact force and the operational-space model.

    xdd = xdd_d + M_d^-1 (f - B_d e' - K_d e); F = M_x xdd + V_x + G_x - f; tau = J^T F, so
    the closed loop is the desired impedance when the model is exact.
    """
    f = np.asarray(contact_force, dtype=np.float64)
    ops = operational_space(leg, q, v)
    e = ops.foot - foot_ref.position
    ed = ops.foot_velocity - foot_ref.velocity
    rhs = f - impedance.damping @ ed - impedance.stiffness @ e
    xdd = foot_ref.acceleration + np.linalg.solve(impedance.mass, rhs)
    force = ops.mass_matrix @ xdd + ops.velocity_forces + ops.gravity - f
    return frozen(ops.jacobian.T @ force)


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
            return replace(self, last_force_n=force_n, last_position_m=position_m)
        phi = -(position_m - self.last_position_m)
        k, p = self.stiffness_n_per_m, self.covariance
        if abs(phi) >= self.min_step_m:
            y = force_n - self.last_force_n
            gain = p * phi / (self.forgetting + phi * p * phi)
            k = k + gain * (y - phi * k)
            p = (p - gain * phi * p) / self.forgetting
            lo, hi = self.bounds_n_per_m
            k = min(max(k, lo), hi)
        return replace(
            self,
            stiffness_n_per_m=k,
            covariance=p,
            last_force_n=force_n,
            last_position_m=position_m,
        )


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

    @classmethod
    def make(cls, angle_rad: float, position_axes: tuple[bool, bool]) -> ConstraintFrame:
        """{C} rotated by ``angle_rad`` from world (x, z); ``position_axes`` the diagonal of S."""
        if not math.isfinite(angle_rad):
            raise ControlError(f"angle_rad must be finite, got {angle_rad!r}")
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        sel = np.diag([1.0 if a else 0.0 for a in position_axes])
        return cls(frozen([[c, -s], [s, c]]), frozen(sel))

    @property
    def force_selection(self) -> FloatArray:
        """S' = I - S."""
        return frozen(np.eye(2) - self.selection)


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


def coulomb_friction(
    coefficient: float,
    normal_n: float,
    velocity: npt.ArrayLike,
    slide_speed_m_s: float = SLIDE_SPEED_M_S,
) -> FloatArray:
    """The friction a surface puts on a foot sliding at ``velocity``: -mu N tanh(v / v_s).

    Per axis (in the frame of ``velocity``); the tanh is a sign smoothed over
    ``slide_speed_m_s``. ControlError for a negative or non-finite coefficient or speed.
    """
    if not (math.isfinite(coefficient) and coefficient >= 0.0):
        raise ControlError(
            f"friction coefficient must be a finite number >= 0, got {coefficient!r}"
        )
    if not (math.isfinite(slide_speed_m_s) and slide_speed_m_s > 0.0):
        raise ControlError(f"slide speed must be a finite number > 0, got {slide_speed_m_s!r}")
    v = np.asarray(velocity, dtype=np.float64)
    return frozen(-coefficient * max(normal_n, 0.0) * np.tanh(v / slide_speed_m_s))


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
    of the friction: ``coulomb_friction`` of the desired normal force along the reference's
    velocity, fed forward where it acts. It never depends on what the foot does, so it cannot
    wind up, and it is smooth because the reference is.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ControlError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    rot, sel, fsel = frame.rotation, frame.selection, frame.force_selection
    qa, va = np.asarray(q, dtype=np.float64), np.asarray(v, dtype=np.float64)
    ops = operational_space(leg, qa, va, terms)
    x_c = rot.T @ ops.foot
    xd_c = rot.T @ ops.foot_velocity
    m_c = rot.T @ ops.mass_matrix @ rot
    # Position law along S.
    e = rot.T @ foot_ref.position - x_c
    ed = rot.T @ foot_ref.velocity - xd_c
    acc = sel @ (rot.T @ foot_ref.acceleration + gains.kv_per_s * ed + gains.kp_per_s2 * e)
    # Force law along S'.
    f_c = rot.T @ np.asarray(contact_force, dtype=np.float64)
    f_d = fsel @ np.asarray(desired_force_c, dtype=np.float64)
    e_f = fsel @ (f_d - f_c)
    lim = gains.force.integral_limit_ns
    integral = np.clip(state.integral_ns + e_f * dt_s, -lim, lim)
    estimates = tuple(
        est.update(float(f_c[j]), float(x_c[j])) if fsel[j, j] else est
        for j, est in enumerate(state.estimates)
    )
    k_e = np.array([est.stiffness_n_per_m for est in estimates])
    m_axis = np.diag(m_c)
    g = gains.force
    push = f_d + (m_axis / k_e) * (g.kp_per_s2 * e_f + g.ki_per_s3 * integral)
    f_force = fsel @ (-push - m_axis * g.kv_per_s * xd_c)
    # Along the position axes the measured contact force is cancelled, as the model-based law
    # M_x xdd + V_x + G_x - f would, where it acts: the position loop then sees free space.
    if friction is None:
        f_cancel = rot @ (-contact_cancel_gain * (sel @ f_c))
    else:
        # The normal force wanted, not the measured one: a measured normal in this term
        # closes a second loop (more push, more normal, more push) that ran away to 3 x 40 N.
        normal_n = float(np.clip(f_d, 0.0, None).sum())
        expected = coulomb_friction(friction, normal_n, rot.T @ foot_ref.velocity)
        f_cancel = rot @ (-(sel @ expected))
    force = rot @ (m_c @ acc + f_force) + ops.velocity_forces + ops.gravity
    tau = (
        ops.jacobian.T @ force
        + contact_jacobian(leg, qa, contact_offset_m, ops.jacobian).T @ f_cancel
    )
    return HybridOutput(
        frozen(tau),
        ForceState(frozen(integral), estimates),
        frozen(e_f),
    )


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
    zero = np.zeros(2)
    frame = ConstraintFrame.make(0.0, (False, False))
    hybrid = HybridGains(frozen(zero), frozen(zero), gains)
    foot = leg.foot(q) if terms is None else terms.foot
    ref = TrajectorySample(0.0, foot, frozen(zero), frozen(zero))
    return hybrid_control(
        leg, hybrid, frame, ref, desired_force, contact_force, state, q, v, dt_s, terms=terms
    )
