"""The HypoSEA torque loop under the joint controllers: joint torque -> rotor setpoint.

A desired joint torque becomes a desired spring deflection through the inverse of the
hypocycloid torque curve, then a rotor position setpoint q_r = N (q_l + q_e) for the motor
board, in counts of 1e-5 rad. The curve rises from zero to a peak (about 116-120 degrees of
deflection) and falls after it, so the inverse exists only below the peak torque; the peak
comes in closed form from ``backend.hyposea.spring_peak_deflection``.

Beyond what the spring can give the request is refused (ControlError) unless ``saturate`` is
set, in which case the torque is clamped just below the largest one reachable and the result
says so. What is reachable is the lower of the peak torque and the torque at the mechanical
deflection limit (``max_deflection_rad``, pi/2 on the HypoSEA-v2, which comes first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy.typing as npt

from backend.control.errors import ControlError
from backend.control.mat2 import as_vec2
from backend.hyposea import (
    HypoSeaParams,
    spring_peak_deflection,
    spring_torque,
    spring_torque_and_stiffness,
)
from drivers.frozen import quick_constructor
from drivers.messages import Command, InputMode

#: Rotor position resolution of the motor board's setpoint.
RAD_PER_COUNT = 1e-5
#: Saturated requests are clamped to this fraction of the reachable torque (keeps the
#: inverse well conditioned: the stiffness vanishes at the peak).
SATURATION_FRACTION = 0.999
#: A Newton step shorter than this ends the inversion [rad]: the next one would be of its
#: square (1e-14 rad), and a count of the rotor is 1e-5 rad (6e-7 rad of deflection through
#: the ratio 17).
NEWTON_STEP_RAD = 1e-7


@dataclass(frozen=True, slots=True)
class SpringPeak:
    """Where the hypocycloid torque curve peaks."""

    deflection_rad: float
    """q_e at the peak."""
    torque_nm: float
    """tau_e at the peak: the largest spring torque."""


def spring_peak(params: HypoSeaParams) -> SpringPeak:
    """The peak of tau_e(q_e) on (0, pi), in closed form (``hyposea.spring_peak_deflection``:
    the root of d tau_e / d q_e as a quadratic in cos q_e), so no search per call."""
    k, r, p = params.spring_k_n_per_m, params.spring_r_m, params.pretension_m
    q = spring_peak_deflection(r, p)
    return SpringPeak(q, spring_torque(q, k, r, p))


@dataclass(frozen=True, slots=True)
class DeflectionCommand:
    """A desired spring deflection for a desired joint torque."""

    torque_nm: float
    """Torque the deflection gives (the request, or its clamped value when saturated)."""
    deflection_rad: float
    """q_e with tau_e(q_e) = torque_nm."""
    saturated: bool
    """The request exceeded what the spring can give and was clamped."""


def reachable_torque_nm(params: HypoSeaParams) -> float:
    """Largest |torque| the spring can give: peak or mechanical limit, whichever is lower."""
    return SpringLimit.of(params).torque_nm


@dataclass(frozen=True, slots=True)
class SpringLimit:
    """What the spring can give: the deflection and torque the inverse may reach."""

    peak: SpringPeak
    """Where the curve peaks."""
    deflection_rad: float
    """The lower of the peak's deflection and the mechanical limit."""
    torque_nm: float
    """tau_e there: the reachable torque."""

    @classmethod
    def of(cls, params: HypoSeaParams) -> SpringLimit:
        """The limit of one actuator (a few transcendental calls: loops keep it anyway)."""
        peak = spring_peak(params)
        q_max = min(peak.deflection_rad, params.max_deflection_rad)
        k, r, p = params.spring_k_n_per_m, params.spring_r_m, params.pretension_m
        return cls(peak, q_max, spring_torque(q_max, k, r, p))


def deflection_for_torque(
    tau_nm: float,
    params: HypoSeaParams,
    *,
    saturate: bool = False,
    limit: SpringLimit | None = None,
    guess_rad: float | None = None,
) -> DeflectionCommand:
    """Invert tau_e below the peak: safeguarded Newton (bisection fallback) on spring_torque.

    Odd in the torque. Refuses (ControlError) beyond the reachable torque, or clamps with
    ``saturate``. ``limit`` is ``SpringLimit.of(params)``, passed in by loops that run often;
    ``guess_rad`` (the last tick's deflection) starts Newton next to the answer.
    """
    if not math.isfinite(tau_nm):
        raise ControlError(f"desired torque must be finite, got {tau_nm!r}")
    k, r, p = params.spring_k_n_per_m, params.spring_r_m, params.pretension_m
    lim = SpringLimit.of(params) if limit is None else limit
    peak, q_max, tau_max = lim.peak, lim.deflection_rad, lim.torque_nm
    target = abs(tau_nm)
    saturated = False
    if target > tau_max:
        if not saturate:
            where = "peak" if q_max == peak.deflection_rad else "deflection limit"
            raise ControlError(
                f"torque {tau_nm:.6g} Nm is beyond the spring's {where}: |tau| <= "
                f"{tau_max:.6g} Nm (peak {peak.torque_nm:.6g} Nm at "
                f"{math.degrees(peak.deflection_rad):.2f} deg)"
            )
        target, saturated = SATURATION_FRACTION * tau_max, True
    q = _invert(target, k, r, p, lim, guess_rad)
    return DeflectionCommand(math.copysign(target, tau_nm), math.copysign(q, tau_nm), saturated)


def _invert(
    target: float, k: float, r: float, p: float, lim: SpringLimit, guess_rad: float | None
) -> float:
    """q_e in [0, the limit's deflection] with tau_e(q_e) = ``target`` (0 <= target <= the
    limit's torque): safeguarded Newton from ``guess_rad``, bisection when a step leaves the
    bracket (the slope vanishes at the peak and, without pretension, at zero)."""
    q_max, tau_max = lim.deflection_rad, lim.torque_nm
    lo, hi = 0.0, q_max
    if guess_rad is not None and math.isfinite(guess_rad) and 0.0 < abs(guess_rad) < q_max:
        q = abs(guess_rad)
    else:
        q = q_max * target / tau_max  # the curve is roughly linear-to-cubic: a fair guess
    tol = 1e-12 * max(tau_max, 1.0)
    for _ in range(100):
        tau, slope = spring_torque_and_stiffness(q, k, r, p)  # one sine and cosine for both
        f = tau - target
        if abs(f) <= tol:
            break
        if f < 0.0:
            lo = q
        else:
            hi = q
        step = q - f / slope if slope > 0.0 else math.nan
        if lo < step < hi:
            if abs(step - q) < NEWTON_STEP_RAD:
                # Converged: the step's own error is of its square (1e-14 rad), so the
                # torque there need not be evaluated again (one call fewer per joint).
                return step
            q = step
        else:
            q = 0.5 * (lo + hi)
    return q


@dataclass(frozen=True, slots=True)
class RotorSetpoint:
    """What the motor board is sent for one joint."""

    deflection: DeflectionCommand
    """The spring deflection behind it."""
    rotor_rad: float
    """q_r = N (q_l + q_e)."""
    counts: int
    """q_r in board counts (1e-5 rad), rounded to the nearest."""


def rotor_setpoint(
    tau_nm: float,
    link_rad: float,
    params: HypoSeaParams,
    *,
    saturate: bool = False,
    limit: SpringLimit | None = None,
    guess_rad: float | None = None,
) -> RotorSetpoint:
    """Desired joint torque at link angle q_l -> rotor setpoint for the board."""
    if not math.isfinite(link_rad):
        raise ControlError(f"link angle must be finite, got {link_rad!r}")
    d = deflection_for_torque(tau_nm, params, saturate=saturate, limit=limit, guess_rad=guess_rad)
    q_r = params.gear_ratio * (link_rad + d.deflection_rad)
    return RotorSetpoint(d, q_r, round(q_r / RAD_PER_COUNT))


def leg_rotor_setpoints(
    tau_nm: tuple[float, float],
    link_rad: tuple[float, float],
    params: HypoSeaParams,
    *,
    saturate: bool = False,
) -> tuple[RotorSetpoint, RotorSetpoint]:
    """(hip, knee) torques and link angles -> (hip, knee) rotor setpoints."""
    return (
        rotor_setpoint(tau_nm[0], link_rad[0], params, saturate=saturate),
        rotor_setpoint(tau_nm[1], link_rad[1], params, saturate=saturate),
    )


class TorqueLoop:
    """The torque loop of the leg's two HypoSEAs: (hip, knee) torques -> board COMMANDs.

    Each desired joint torque becomes a rotor position setpoint (``rotor_setpoint``) sent in
    POSITION mode: the board's position loop on the rotor then winds the spring to the
    deflection that gives the torque. Requests beyond what the spring can give are clamped
    (a control loop must not stop on one large torque) and counted.
    """

    __slots__ = ("_constants", "_last", "_limit", "params", "saturations")

    def __init__(self, params: HypoSeaParams) -> None:
        self.params = params
        self._limit = SpringLimit.of(params)
        self._last: list[float | None] = [None, None]  # each joint's last deflection
        # What every tick reads: the spring (K_e, r, p), the gear ratio, the reachable torque.
        self._constants = (
            params.spring_k_n_per_m,
            params.spring_r_m,
            params.pretension_m,
            params.gear_ratio,
            self._limit.torque_nm,
        )
        self.saturations = 0
        """Requests clamped to the reachable torque so far."""

    @property
    def reachable_torque_nm(self) -> float:
        """Largest |torque| either joint can be given."""
        return self._limit.torque_nm

    def setpoints(
        self, tau_nm: npt.ArrayLike, link_rad: npt.ArrayLike
    ) -> tuple[RotorSetpoint, RotorSetpoint]:
        """(hip, knee) torques at (hip, knee) link angles -> (hip, knee) rotor setpoints."""
        t0, t1 = as_vec2(tau_nm, "torques (hip, knee)")
        q0, q1 = as_vec2(link_rad, "link angles (hip, knee)")
        lim, last, p = self._limit, self._last, self.params
        hip = rotor_setpoint(t0, q0, p, saturate=True, limit=lim, guess_rad=last[0])
        knee = rotor_setpoint(t1, q1, p, saturate=True, limit=lim, guess_rad=last[1])
        self._last = [hip.deflection.deflection_rad, knee.deflection.deflection_rad]
        self.saturations += int(hip.deflection.saturated) + int(knee.deflection.saturated)
        return hip, knee

    def commands(self, tau_nm: npt.ArrayLike, link_rad: npt.ArrayLike) -> tuple[Command, Command]:
        """The POSITION-mode COMMANDs of the (hip, knee) boards for these torques.

        The same setpoints as ``setpoints`` without the records of each (the tick's path).
        """
        t0, t1 = as_vec2(tau_nm, "torques (hip, knee)")
        q0, q1 = as_vec2(link_rad, "link angles (hip, knee)")
        if not all(map(math.isfinite, (t0, t1, q0, q1))):
            raise ControlError(
                f"torques and link angles must be finite, got {(t0, t1)}, {(q0, q1)}"
            )
        lim, last = self._limit, self._last
        k, r, pre, n, tau_max = self._constants
        # Unrolled over the two joints: this runs on every tick of every controller.
        target = abs(t0)
        if target > tau_max:
            target = SATURATION_FRACTION * tau_max
            self.saturations += 1
        e0 = math.copysign(_invert(target, k, r, pre, lim, last[0]), t0)
        target = abs(t1)
        if target > tau_max:
            target = SATURATION_FRACTION * tau_max
            self.saturations += 1
        e1 = math.copysign(_invert(target, k, r, pre, lim, last[1]), t1)
        last[0], last[1] = e0, e1
        return (
            _command(_POSITION, round(n * (q0 + e0) / RAD_PER_COUNT), 0.0, 0),
            _command(_POSITION, round(n * (q1 + e1) / RAD_PER_COUNT), 0.0, 0),
        )


#: Two per tick (plain stores, not object.__setattr__ per field).
_command = quick_constructor(Command)
_POSITION = int(InputMode.POSITION)
