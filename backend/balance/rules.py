"""The three rules of seed 000's balance controller, as pure functions of the centroid state.

Angles and signs (docs/balance-controller.md has the figure): world x forward, z up; the
seed's (x, y) plane is our (x, z). The leg angle ``theta_l`` is the seed's
``atan((x_c - x_f) / (y_c - y_f))``: positive when the centre of mass is ahead of the foot.
``tau_c`` is the moment of the ground reaction force about the centre of mass about +y
(clockwise in a drawing with x right and z up), which is the sense the seed's formula for
F_fx implies; our body pitch is about +y too, so a positive ``tau_c`` pitches the body forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.balance.errors import BalanceError

#: Standard gravity [m/s^2] (the plant's).
GRAVITY = 9.81


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise BalanceError(f"{name} must be a finite number > 0, got {value!r}")


def peak_grf_n(mass_kg: float, stance_s: float, flight_s: float, g: float = GRAVITY) -> float:
    """Seed 000: F_peak = pi m g (T_S + T_F) / (2 T_S), the sinusoid whose impulse over the
    stance equals gravity's over the whole stride."""
    _positive("mass_kg", mass_kg)
    _positive("stance_s", stance_s)
    if not (math.isfinite(flight_s) and flight_s >= 0.0):
        raise BalanceError(f"flight_s must be a finite number >= 0, got {flight_s!r}")
    return math.pi * mass_kg * g * (stance_s + flight_s) / (2.0 * stance_s)


def sinusoid_peak_for_impulse(impulse_ns: float, t_s: float, stance_s: float) -> float:
    """Peak of the sinusoid ``F sin(pi t / T_S)`` whose impulse from t to T_S is ``impulse_ns``.

    The remaining impulse of the sinusoid is F T_S (1 + cos(pi t / T_S)) / pi; the re-planned
    peak makes the stance end with the momentum asked for, whatever happened so far.
    """
    remaining = stance_s * (1.0 + math.cos(math.pi * min(max(t_s / stance_s, 0.0), 1.0)))
    if remaining <= 1e-9:
        return 0.0
    return math.pi * impulse_ns / remaining


@dataclass(frozen=True, slots=True)
class LegPolar:
    """The centre of mass seen from the foot, in the seed's polar coordinates."""

    theta_l_rad: float
    """atan2(x_c - x_f, z_c - z_f): positive with the centre of mass ahead of the foot."""
    length_m: float
    """Distance from the foot to the centre of mass."""


def leg_polar(com_xz: tuple[float, float], foot_xz: tuple[float, float]) -> LegPolar:
    """Polar coordinates of the centre of mass about the foot."""
    dx, dz = com_xz[0] - foot_xz[0], com_xz[1] - foot_xz[1]
    return LegPolar(math.atan2(dx, dz), math.hypot(dx, dz))


def horizontal_grf_n(
    vertical_n: float, tau_c_nm: float, com_xz: tuple[float, float], foot_xz: tuple[float, float]
) -> float:
    """Seed 000: F_fx = ((x_c - x_f) F_fy - tau_c) / (y_c - y_f).

    With tau_c = 0 the force points along the leg, through the centre of mass: no moment.
    """
    dz = com_xz[1] - foot_xz[1]
    if not dz > 0.05:
        raise BalanceError(f"the centre of mass must be above the foot (dz = {dz:.3f} m)")
    return ((com_xz[0] - foot_xz[0]) * vertical_n - tau_c_nm) / dz


def centroidal_torque_nm(
    pitch_error_rad: float, angular_momentum_nms: float, k_p: float, k_d: float
) -> float:
    """The seed's tau_c = K_cP theta_c + K_cD L_c, with our signs.

    ``pitch_error_rad`` = pitch - pitch_desired and ``angular_momentum_nms`` the centroidal
    angular momentum, both about +y like tau_c, so the restoring torque opposes both:
    tau_c = -(k_p error + k_d L). (The seed's theta_c mixes body and leg angles with K_lb;
    here the leg angle enters through foot placement instead.)
    """
    return -(k_p * pitch_error_rad + k_d * angular_momentum_nms)


def touchdown_foot_offset_m(
    speed_mps: float, speed_desired_mps: float, stance_s: float, k_speed: float
) -> float:
    """Where to put the foot ahead of the centre of mass at touchdown (Raibert's rule).

    Half the distance the centre of mass travels during the stance keeps the speed (the leg
    sweeps symmetrically), plus ``k_speed`` times the speed error to slow down or speed up.
    """
    return 0.5 * speed_mps * stance_s + k_speed * (speed_mps - speed_desired_mps)


def swing_phase(t_since_liftoff_s: float, flight_s: float) -> float:
    """Seed 000: sigma = pi (t - t_LO) / T_F + pi / 2, from pi/2 at lift-off to 3 pi/2."""
    return math.pi * t_since_liftoff_s / flight_s + 0.5 * math.pi
