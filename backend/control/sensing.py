"""What the leg controllers know of the stand: joint state and spring torques from telemetry.

The Knee and Hip boards each report their link encoder (``twin_pos``) and spring deflection;
the link velocity is the encoder's difference over the boards' own timestamps, low-pass
filtered (1e-5 rad counts at 1 kHz quantize the raw difference to 0.01 rad/s). The spring
torque tau_e(q_e) is the torque the actuator really puts on the joint: with the model's
gravity and velocity terms it gives the force the environment exerts on the foot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy.typing as npt

from backend.arrays import frozen
from backend.control import mat2
from backend.control.compliance import contact_force_map, contact_jacobian2, contact_offset
from backend.control.errors import ControlError
from backend.control.leg import FloatArray, LegTerms, StandLeg, TermFloats
from backend.control.mat2 import Mat2, Vec2
from backend.hyposea import HypoSeaParams, spring_torque
from drivers.frozen import quick_constructor
from drivers.messages import Telemetry

#: Cut-off of the link velocity filter [Hz]: well above the leg's motions, below the noise.
VELOCITY_FILTER_HZ = 150.0
#: Frames further apart than this [s] restart the velocity estimate (a gap, not a tick).
MAX_GAP_S = 0.05


@dataclass(frozen=True, slots=True)
class LegReading:
    """The leg's state at one control tick, in (hip, knee) order."""

    t_s: float
    """Board time since the first frame [s]."""
    dt_s: float
    """Time since the previous reading [s]."""
    q: FloatArray
    """Link angles [rad]."""
    v: FloatArray
    """Link velocities, filtered [rad/s]."""
    spring_torque_nm: FloatArray
    """tau_e of each spring: the torque the actuator puts on its joint [Nm]."""


#: Built on every tick (plain stores, not object.__setattr__ per field).
_leg_reading = quick_constructor(LegReading)


class LegSensing:
    """Turns (hip, knee) telemetry frames into ``LegReading``s (keeps the velocity filter)."""

    __slots__ = ("_alpha", "_first_us", "_last_q", "_last_us", "_nominal_dt", "_params", "_v")

    def __init__(self, params: HypoSeaParams, nominal_dt_s: float = 1e-3) -> None:
        if not (math.isfinite(nominal_dt_s) and nominal_dt_s > 0.0):
            raise ControlError(f"nominal_dt_s must be a finite number > 0, got {nominal_dt_s!r}")
        self._params = params
        self._nominal_dt = nominal_dt_s
        self._first_us: int | None = None
        self._last_us = 0
        self._last_q: tuple[float, float] = (0.0, 0.0)
        self._v: tuple[float, float] = (0.0, 0.0)
        # The filter's gain for the last frame interval: the boards' period rarely changes.
        self._alpha: tuple[float, float] = (math.nan, 0.0)

    def read(self, hip: Telemetry, knee: Telemetry, board_time_us: int) -> LegReading:
        """One reading from the latest frame of each board, stamped with the board time."""
        q = (hip.twin_pos * 1e-5, knee.twin_pos * 1e-5)
        v = self._v
        if self._first_us is None:
            self._first_us = board_time_us
            dt = self._nominal_dt
            v = (0.0, 0.0)
        else:
            dt = (board_time_us - self._last_us) * 1e-6
            if dt <= 0.0:  # the same frame again: nothing new to differentiate
                dt = self._nominal_dt
            elif dt > MAX_GAP_S:
                v = (0.0, 0.0)
            else:
                last_dt, alpha = self._alpha
                if dt != last_dt:
                    alpha = 1.0 - math.exp(-2.0 * math.pi * VELOCITY_FILTER_HZ * dt)
                    self._alpha = (dt, alpha)
                (l0, l1), (v0, v1) = self._last_q, v
                v = (v0 + alpha * ((q[0] - l0) / dt - v0), v1 + alpha * ((q[1] - l1) / dt - v1))
        self._v = v
        self._last_us = board_time_us
        self._last_q = q
        p = self._params
        k, r, pre = p.spring_k_n_per_m, p.spring_r_m, p.pretension_m
        # One read-only buffer, the three fields views of it (one numpy call, not three).
        buf = frozen(
            (
                *q,
                *v,
                spring_torque(hip.deflection * 1e-5, k, r, pre),
                spring_torque(knee.deflection * 1e-5, k, r, pre),
            )
        )
        return _leg_reading(
            (board_time_us - self._first_us) * 1e-6, dt, buf[0:2], buf[2:4], buf[4:6]
        )


def contact_force_estimate(
    leg: StandLeg,
    reading: LegReading,
    contact_offset_m: npt.ArrayLike,
    terms: LegTerms | None = None,
) -> FloatArray:
    """The environment's force on the foot, world (x, z), from the springs' torques.

    Quasi-static: M qdd + C qd + g = tau_e + J_c^T f, with qdd left out (a differentiated
    velocity is too noisy, and the contact tasks move slowly), so f = J_c^-T (g + C qd - tau_e)
    with J_c the Jacobian of the contact point at ``contact_offset_m`` from the foot centre
    (``terms``: ``leg.terms`` at the reading, if the caller has them).
    """
    return mat2.vec_array(contact_force_floats(leg, reading, contact_offset_m, terms))


def contact_force_floats(
    leg: StandLeg,
    reading: LegReading,
    contact_offset_m: npt.ArrayLike,
    terms: LegTerms | None = None,
) -> Vec2:
    """``contact_force_estimate`` as floats, for the laws that go on computing with it."""
    t = leg.terms(reading.q, reading.v) if terms is None else terms
    jac = contact_jacobian2(t.floats.jacobian, contact_offset(contact_offset_m))
    s0, s1 = reading.spring_torque_nm.tolist()
    return contact_force_from(contact_force_map(jac), t.floats, (s0, s1))


def contact_force_from(
    contact_force_map_a: Mat2, floats: TermFloats, spring_torque_nm: Vec2
) -> Vec2:
    """f = A (g + C qd + F - tau_e) on floats, A = J_c^-T (``compliance.contact_force_map``),
    for a caller that has A and the terms already (the quasi-static estimate of
    ``contact_force_estimate``)."""
    (g0, g1), (c0, c1), (f0, f1) = floats.gravity, floats.coriolis_v, floats.friction
    s0, s1 = spring_torque_nm
    return mat2.apply(contact_force_map_a, (g0 + c0 + f0 - s0, g1 + c1 + f1 - s1))
