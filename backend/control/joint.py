"""Joint-space control of the stand leg: independent-joint PID, the five PD variants of the
direct-drive-arm study, computed torque and feedforward outside the servo loop.

Every law is a pure function of (gains, model, reference, measured state) returning the joint
torques (hip, knee); the PID's integrator is an explicit frozen state passed in and returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from backend.control.errors import ControlError
from backend.control.leg import FloatArray, StandLeg, frozen
from backend.control.trajectory import TrajectorySample


def _gain(name: str, value: npt.ArrayLike, dim: int, *, positive: bool = False) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(dim, float(a))
    if a.shape != (dim,) or not np.isfinite(a).all() or (a < 0.0).any():
        raise ControlError(f"{name} must be {dim} finite numbers >= 0, got {value!r}")
    if positive and not (a > 0.0).all():
        raise ControlError(f"{name} must be > 0, got {value!r}")
    return frozen(a)


class AntiWindup(StrEnum):
    """What the PID does with its integrator while the output is saturated."""

    NONE = "none"
    """Integrate regardless (the windup the tests compare against)."""
    CLAMP = "clamp"
    """Conditional integration: stop integrating while saturated and pushing further out."""
    BACK_CALCULATION = "back_calculation"
    """Bleed the integrator by (saturated - unsaturated output) / tracking time."""


@dataclass(frozen=True, slots=True)
class PidGains:
    """Independent-joint PID gains and output limits (one entry per joint, or one for all)."""

    kp: FloatArray
    """Proportional gain [Nm/rad]."""
    ki: FloatArray
    """Integral gain [Nm/(rad s)]."""
    kd: FloatArray
    """Derivative gain on the velocity error [Nm s/rad]."""
    output_limit: FloatArray
    """Symmetric output limit |u| <= limit [Nm]."""
    anti_windup: AntiWindup = AntiWindup.CLAMP
    """Integrator protection while saturated."""
    tracking_time_s: float = 0.05
    """Back-calculation time constant."""

    @classmethod
    def make(
        cls,
        kp: npt.ArrayLike,
        ki: npt.ArrayLike,
        kd: npt.ArrayLike,
        output_limit: npt.ArrayLike,
        *,
        dim: int = 2,
        anti_windup: AntiWindup = AntiWindup.CLAMP,
        tracking_time_s: float = 0.05,
    ) -> PidGains:
        """Validated gains; scalars apply to every joint."""
        if not (math.isfinite(tracking_time_s) and tracking_time_s > 0.0):
            raise ControlError(f"tracking_time_s must be > 0, got {tracking_time_s!r}")
        return cls(
            _gain("kp", kp, dim),
            _gain("ki", ki, dim),
            _gain("kd", kd, dim),
            _gain("output_limit", output_limit, dim, positive=True),
            AntiWindup(anti_windup),
            float(tracking_time_s),
        )


@dataclass(frozen=True, slots=True)
class PidState:
    """The PID's memory: the integral of the error."""

    integral: FloatArray
    """Integral of the position error [rad s]."""

    @classmethod
    def zero(cls, dim: int = 2) -> PidState:
        """A fresh integrator."""
        return cls(frozen(np.zeros(dim)))


@dataclass(frozen=True, slots=True)
class PidOutput:
    """One PID step: the (limited) output, whether it saturated, and the next state."""

    output: FloatArray
    """Limited output."""
    saturated: npt.NDArray[np.bool_]
    """Which joints hit their limit."""
    state: PidState
    """State for the next step."""


def pid_step(
    gains: PidGains,
    state: PidState,
    error: npt.ArrayLike,
    error_rate: npt.ArrayLike,
    dt_s: float,
    feedforward: npt.ArrayLike = 0.0,
) -> PidOutput:
    """u = sat(ff + Kp e + Ki int e + Kd de/dt), with the chosen anti-windup."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ControlError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    e = np.asarray(error, dtype=np.float64)
    de = np.asarray(error_rate, dtype=np.float64)
    integral = state.integral + e * dt_s
    raw = (
        np.asarray(feedforward, dtype=np.float64)
        + gains.kp * e
        + gains.ki * integral
        + gains.kd * de
    )
    out = np.clip(raw, -gains.output_limit, gains.output_limit)
    saturated = out != raw
    if gains.anti_windup is AntiWindup.CLAMP:
        # Keep the old integral only where saturated *and* the error drives further out.
        winding = saturated & (np.sign(e) == np.sign(raw))
        integral = np.where(winding, state.integral, integral)
    elif gains.anti_windup is AntiWindup.BACK_CALCULATION:
        ki = np.where(gains.ki > 0.0, gains.ki, 1.0)
        integral = integral + (out - raw) / ki * (dt_s / gains.tracking_time_s)
    saturated.flags.writeable = False
    return PidOutput(frozen(out), saturated, PidState(frozen(integral)))


def _sign(x: float) -> float:
    """``np.sign`` of one float (NaN stays NaN, so it equals nothing)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x if x != x else 0.0


class PidTick:
    """``pid_step`` of two joints on floats, with the integrator kept inside.

    The same operations in the same order as ``pid_step`` on 2-vectors, so the same floats
    (each numpy call on a 2-vector costs more in call overhead than in arithmetic); the gains
    are read once. ``pid_step`` stays the reference law and tests hold this one to it bit
    for bit.
    """

    __slots__ = ("_gains", "_i0", "_i1", "_kd", "_ki", "_kp", "_lim", "_mode", "_track")

    def __init__(self, gains: PidGains, state: PidState | None = None) -> None:
        if gains.kp.shape != (2,):
            raise ControlError(f"PidTick runs two joints, got gains for {gains.kp.shape[0]}")
        self._gains = gains
        self._kp, self._ki, self._kd = gains.kp.tolist(), gains.ki.tolist(), gains.kd.tolist()
        self._lim = gains.output_limit.tolist()
        self._mode = gains.anti_windup
        self._track = gains.tracking_time_s
        start = PidState.zero() if state is None else state
        if start.integral.shape != (2,):
            raise ControlError(f"PidTick needs a 2-joint state, got {start.integral.shape}")
        self._i0, self._i1 = start.integral.tolist()

    @property
    def gains(self) -> PidGains:
        """The gains, read once at construction (read-only: a new tick takes new gains)."""
        return self._gains

    @property
    def state(self) -> PidState:
        """The integrator now."""
        return PidState(frozen((self._i0, self._i1)))

    def step(
        self, e0: float, e1: float, de0: float, de1: float, dt_s: float
    ) -> tuple[float, float]:
        """Limited outputs (hip, knee) for errors ``e`` and error rates ``de``; moves the
        integrator (a bad ``dt_s`` is refused before it does)."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ControlError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        (kp0, kp1), (ki0, ki1), (kd0, kd1) = self._kp, self._ki, self._kd
        (lim0, lim1), old0, old1 = self._lim, self._i0, self._i1
        i0, i1 = old0 + e0 * dt_s, old1 + e1 * dt_s
        # 0.0 + as pid_step adds its default feedforward first (-0.0 becomes 0.0 there too).
        raw0 = 0.0 + kp0 * e0 + ki0 * i0 + kd0 * de0
        raw1 = 0.0 + kp1 * e1 + ki1 * i1 + kd1 * de1
        # max(raw, ...) first keeps a NaN, as np.clip does.
        out0, out1 = min(max(raw0, -lim0), lim0), min(max(raw1, -lim1), lim1)
        mode = self._mode
        if mode is AntiWindup.CLAMP:
            if out0 != raw0 and _sign(e0) == _sign(raw0):
                i0 = old0
            if out1 != raw1 and _sign(e1) == _sign(raw1):
                i1 = old1
        elif mode is AntiWindup.BACK_CALCULATION:
            bleed = dt_s / self._track
            i0 = i0 + (out0 - raw0) / (ki0 if ki0 > 0.0 else 1.0) * bleed
            i1 = i1 + (out1 - raw1) / (ki1 if ki1 > 0.0 else 1.0) * bleed
        self._i0, self._i1 = i0, i1
        return out0, out1


@dataclass(frozen=True, slots=True)
class PdGains:
    """Diagonal PD gains of a servo loop (Kp on position error, Kv on velocity error)."""

    kp: FloatArray
    """Position gain, per joint."""
    kv: FloatArray
    """Velocity gain, per joint."""

    @classmethod
    def make(cls, kp: npt.ArrayLike, kv: npt.ArrayLike, dim: int = 2) -> PdGains:
        """Validated gains; scalars apply to every joint."""
        return cls(_gain("kp", kp, dim), _gain("kv", kv, dim))

    @classmethod
    def critically_damped(cls, natural_frequency_rad_s: float, dim: int = 2) -> PdGains:
        """Kp = w^2, Kv = 2 w: e'' + Kv e' + Kp e = 0 critically damped (unit-mass servo)."""
        w = natural_frequency_rad_s
        if not (math.isfinite(w) and w > 0.0):
            raise ControlError(f"natural frequency must be > 0, got {w!r}")
        return cls.make(w * w, 2.0 * w, dim)


class PdVariant(StrEnum):
    """The five controllers of the direct-drive-arm study, plainest first."""

    POSITION = "position"
    """tau = -Kv qd + Kp (q_d - q)."""
    POSITION_GRAVITY = "position_gravity"
    """tau = g(q_d) - Kv qd + Kp (q_d - q)."""
    VELOCITY = "velocity"
    """tau = Kv (qd_d - qd) + Kp (q_d - q)."""
    VELOCITY_GRAVITY = "velocity_gravity"
    """tau = g(q_d) + Kv (qd_d - qd) + Kp (q_d - q)."""
    FULL_DYNAMICS = "full_dynamics"
    """tau = M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d) (+ F(qd_d)) + Kv e_dot + Kp e."""


def _state(q: npt.ArrayLike, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    qa = np.asarray(q, dtype=np.float64)
    va = np.asarray(v, dtype=np.float64)
    if qa.shape != (2,) or va.shape != (2,):
        raise ControlError(f"q and v must be (hip, knee), got shapes {qa.shape}, {va.shape}")
    return qa, va


def feedforward_torque(model: StandLeg, ref: TrajectorySample) -> FloatArray:
    """M(q_d) qdd_d + C(q_d, qd_d) qd_d + g(q_d) + F(qd_d): model terms from the plan only.

    This is the part that may run "outside" the servo loop (notes fig. 10.6): it depends on
    the plan, not the measured state, so it can be computed ahead at a lower rate.
    """
    return model.inverse_dynamics(ref.position, ref.velocity, ref.acceleration)


def pd_torque(
    variant: PdVariant,
    gains: PdGains,
    model: StandLeg,
    ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """One of the five PD laws (see ``PdVariant``)."""
    qa, va = _state(q, v)
    # On floats, joint by joint (the same operations numpy would do on the 2-vectors, each
    # of which costs more in call overhead than in arithmetic).
    (q0, q1), (w0, w1), (r0, r1) = qa.tolist(), va.tolist(), ref.position.tolist()
    (kp0, kp1), (kv0, kv1) = gains.kp.tolist(), gains.kv.tolist()
    e0, e1 = r0 - q0, r1 - q1
    if variant is PdVariant.POSITION or variant is PdVariant.POSITION_GRAVITY:
        s0, s1 = kp0 * e0 - kv0 * w0, kp1 * e1 - kv1 * w1
    else:
        d0, d1 = ref.velocity.tolist()
        s0, s1 = kp0 * e0 + kv0 * (d0 - w0), kp1 * e1 + kv1 * (d1 - w1)
    if variant is PdVariant.FULL_DYNAMICS:
        f0, f1 = feedforward_torque(model, ref).tolist()
        return frozen((f0 + s0, f1 + s1))
    if variant is PdVariant.POSITION_GRAVITY or variant is PdVariant.VELOCITY_GRAVITY:
        g0, g1 = model.gravity(ref.position).tolist()
        return frozen((g0 + s0, g1 + s1))
    return frozen((s0, s1))


def feedforward_control(
    gains: PdGains,
    model: StandLeg,
    ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """tau = tau_ff(desired trajectory) + Kv e_dot + Kp e (the full-dynamics PD variant)."""
    return pd_torque(PdVariant.FULL_DYNAMICS, gains, model, ref, q, v)


def computed_torque(
    gains: PdGains,
    model: StandLeg,
    ref: TrajectorySample,
    q: npt.ArrayLike,
    v: npt.ArrayLike,
) -> FloatArray:
    """Partitioned control: tau = M(q) (qdd_d + Kv e_dot + Kp e) + C(q, qd) qd + g(q) + F(qd).

    ``model`` is what the controller believes: a ``StandLeg.build(model_error=...)`` leg has
    every mass and inertia scaled, and the closed loop becomes the notes' eq. 10.25.
    """
    qa, va = _state(q, v)
    (q0, q1), (w0, w1) = qa.tolist(), va.tolist()
    (a0, a1), (d0, d1) = ref.acceleration.tolist(), ref.velocity.tolist()
    (r0, r1), (kp0, kp1), (kv0, kv1) = ref.position.tolist(), gains.kp.tolist(), gains.kv.tolist()
    servo = np.array(
        (a0 + kv0 * (d0 - w0) + kp0 * (r0 - q0), a1 + kv1 * (d1 - w1) + kp1 * (r1 - q1))
    )
    # RNEA with qdd = servo is exactly M servo + C v + g, in one pass (plus the friction).
    return model.inverse_dynamics(qa, va, servo)
