"""HypoSEA-v2 physics: parameters and the formulas shared by the emulator and the observers.

Conventions (written once here, used everywhere):

- ``q_r`` is the motor (rotor) shaft angle in rad. The gear of ratio ``N`` (rotor-joint ratio,
  17 on the HypoSEA-v2) drives the spring's input side, so the spring input angle is ``q_r / N``.
- ``q_l`` is the link (joint) angle in rad; the joint-elasticity ratio is 1.
- The spring deflection is ``q_e = q_r / N - q_l``; a positive deflection pushes the link
  forward with the hypocycloid torque ``tau_e(q_e)`` and pulls the rotor back with ``tau_e / N``.
- Motor electrics: ``L di/dt + R i + K_T w = v`` with ``w = dq_r/dt`` and motor torque ``K_T i``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Final

from backend.errors import BackendError

#: The HypoSEA-v2 table's limits at the joint (seed 000): the largest tested torque and the
#: largest controlled speed. One place for the description, the URDF and the reports.
JOINT_TORQUE_LIMIT_NM: Final = 65.0
JOINT_SPEED_LIMIT_RAD_S: Final = 10.6


class ModelError(BackendError, ValueError):
    """A physical parameter set is invalid (names the parameter and the allowed range)."""


@dataclass(frozen=True, slots=True)
class HypoSeaParams:
    """Physical parameters of one HypoSEA-v2 actuator and its electrics (SI units)."""

    gear_ratio: float = 17.0
    """Rotor-joint (and elasticity-rotor) reduction N."""
    k_t_nm_per_a: float = 0.3
    """Motor torque constant, equal to the back-EMF constant in V s/rad (12 A -> 61 Nm)."""
    r_ohm: float = 1.2
    """Motor winding resistance (the panel's belief is 2.64; see docs/emulator.md)."""
    l_h: float = 0.0014
    """Motor winding inductance (L/R = 1.2 ms, as the panel's 3 mH / 2.64 ohm)."""
    j_rotor_kgm2: float = 2.5e-5
    """Rotor inertia at the motor shaft (motor and gear input)."""
    b_rotor_nms: float = 2.0e-4
    """Viscous friction at the motor shaft."""
    spring_k_n_per_m: float = 30_820.0
    """Linear spring constant of the hypocycloid mechanism (30.82 N/mm)."""
    spring_r_m: float = 0.024
    """Hypocycloid gear radius (24 mm)."""
    pretension_m: float = 0.010
    """Spring pretension p (0 to 20 mm on the HypoSEA-v2)."""
    max_deflection_rad: float = math.pi / 2
    """Mechanical deflection limit: 2 r (1 - cos q_e) reaches the 48 mm stroke at pi/2."""
    supply_v: float = 25.6
    """Nominal supply (battery) voltage."""
    supply_r_ohm: float = 0.05
    """Internal resistance of the supply: regeneration raises the bus voltage through it."""
    ambient_c: float = 25.0
    """Ambient temperature of the motor's thermal model."""
    thermal_c_j_per_k: float = 60.0
    """Heat capacity of the winding in the one-node thermal model."""
    thermal_r_k_per_w: float = 1.5
    """Thermal resistance from winding to ambient."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ModelError(f"{f.name} must be a finite number, got {value!r}")
        positive = (
            "gear_ratio",
            "k_t_nm_per_a",
            "r_ohm",
            "l_h",
            "j_rotor_kgm2",
            "spring_k_n_per_m",
            "spring_r_m",
            "max_deflection_rad",
            "supply_v",
            "thermal_c_j_per_k",
            "thermal_r_k_per_w",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ModelError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("b_rotor_nms", "pretension_m", "supply_r_ohm"):
            if getattr(self, name) < 0:
                raise ModelError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.pretension_m > 0.020:
            raise ModelError(f"pretension_m must be at most 0.020 m, got {self.pretension_m!r}")

    def with_overrides(self, overrides: dict[str, Any]) -> HypoSeaParams:
        """Return a copy with the named fields replaced; unknown names are refused."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ModelError(f"unknown HypoSEA parameter(s) {unknown}; known: {sorted(known)}")
        return replace(self, **{k: float(v) for k, v in overrides.items()})


def spring_torque(q_e: float, spring_k: float, r: float, p: float) -> float:
    """Hypocycloid spring torque tau_e(q_e) = 2 r K_e (2 r (1 - cos q_e) + p) sin q_e [Nm]."""
    return _torque_cs(math.cos(q_e), math.sin(q_e), spring_k, r, p)


def _torque_cs(cos_q: float, sin_q: float, spring_k: float, r: float, p: float) -> float:
    # The torque formula, written once, from the deflection's cosine and sine.
    return 2.0 * r * spring_k * (2.0 * r * (1.0 - cos_q) + p) * sin_q


def spring_energy(q_e: float, spring_k: float, r: float, p: float) -> float:
    """Energy stored in the spring at deflection q_e, relative to q_e = 0 [J].

    The linear spring is stretched by s = 2 r (1 - cos q_e) beyond its pretension p, so
    E = K_e ((s + p)^2 - p^2) / 2, whose derivative in q_e is ``spring_torque``.
    """
    s = 2.0 * r * (1.0 - math.cos(q_e))
    return 0.5 * spring_k * ((s + p) ** 2 - p**2)


def spring_stiffness(q_e: float, spring_k: float, r: float, p: float) -> float:
    """d tau_e / d q_e [Nm/rad]; zero at q_e = 0 when p = 0."""
    return _stiffness_cs(math.cos(q_e), math.sin(q_e), spring_k, r, p)


def _stiffness_cs(cos_q: float, sin_q: float, spring_k: float, r: float, p: float) -> float:
    # d/dq of 2 r K_e (s + p) sin q with s = 2 r (1 - cos q), written once.
    stretch = 2.0 * r * (1.0 - cos_q)
    return 2.0 * r * spring_k * ((stretch + p) * cos_q + 2.0 * r * sin_q**2)


def spring_torque_and_stiffness(
    q_e: float, spring_k: float, r: float, p: float
) -> tuple[float, float]:
    """(``spring_torque``, ``spring_stiffness``) at one deflection from one sine and cosine,
    for a Newton step that needs both: the same private formulas, so the same floats."""
    c, s = math.cos(q_e), math.sin(q_e)
    return _torque_cs(c, s, spring_k, r, p), _stiffness_cs(c, s, spring_k, r, p)


def spring_peak_deflection(r: float, p: float) -> float:
    """Deflection where tau_e peaks (d tau_e / d q_e = 0), in (pi/2, 2 pi/3] [rad].

    With c = cos q_e the stiffness vanishes where 4 r c^2 - (2 r + p) c - 2 r = 0; the peak is
    the root with c < 0 (120 degrees at p = 0, closer to 90 degrees as p grows).
    """
    b = 2.0 * r + p
    c = (b - math.sqrt(b * b + 32.0 * r * r)) / (8.0 * r)
    return math.acos(c)


def spring_deflection(tau_nm: float, spring_k: float, r: float, p: float) -> float:
    """The deflection below the peak whose spring torque is ``tau_nm`` (inverse of tau_e) [rad].

    tau_e rises monotonically from 0 to its peak, so the inverse exists only up to the peak
    torque; beyond it ModelError is raised. Odd: a negative torque gives a negative deflection.
    """
    q_peak = spring_peak_deflection(r, p)
    target = abs(tau_nm)
    if not math.isfinite(target) or target > spring_torque(q_peak, spring_k, r, p):
        raise ModelError(f"spring torque {tau_nm!r} Nm is beyond the hypocycloid's peak")
    lo, hi = 0.0, q_peak
    # Bisection: robust where the stiffness vanishes (q_e = 0 with p = 0, and at the peak).
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        if spring_torque(mid, spring_k, r, p) < target:
            lo = mid
        else:
            hi = mid
    return math.copysign(0.5 * (lo + hi), tau_nm)


def deflection(q_r: float, q_l: float, gear_ratio: float) -> float:
    """Spring deflection q_e = q_r / N - q_l [rad]."""
    return q_r / gear_ratio - q_l


def rotor_joint_speed_rad_s(p: HypoSeaParams) -> float:
    """The joint speed at which the motor's back-EMF reaches the supply: V / (K_T N) [rad/s].

    The rotor cannot turn faster (25.6 V / (0.3 V s/rad x 17) = 5.0 rad/s at the joint, less
    under load); a link moves faster only while its spring unwinds.
    """
    return p.supply_v / (p.k_t_nm_per_a * p.gear_ratio)


def motor_current_step(i_a: float, v: float, w_rad_s: float, dt: float, p: HypoSeaParams) -> float:
    """Advance L di/dt + R i + K_T w = v by dt exactly for constant v and w (stable at any dt)."""
    i_ss = (v - p.k_t_nm_per_a * w_rad_s) / p.r_ohm
    return i_ss + (i_a - i_ss) * math.exp(-p.r_ohm * dt / p.l_h)


def motor_current_mean(i_a: float, v: float, w_rad_s: float, dt: float, p: HypoSeaParams) -> float:
    """Mean current over the step that ``motor_current_step`` advances from ``i_a`` [A].

    The current relaxes to i_ss = (v - K_T w) / R with the time constant L / R, so its mean
    over dt is i_ss + (i_a - i_ss) (L / (R dt)) (1 - exp(-R dt / L)); times v, the electrical
    energy the step draws, over dt.
    """
    i_ss = (v - p.k_t_nm_per_a * w_rad_s) / p.r_ohm
    tau = p.l_h / p.r_ohm
    return i_ss + (i_a - i_ss) * tau / dt * (1.0 - math.exp(-dt / tau))


def zoh_apparent_inductance(l_h: float, r_ohm: float, dt: float) -> float:
    """The inductance a sampled winding shows when its voltage is held over each step [H].

    Averaging ``motor_current_step`` over the steps before and after sample k gives, exactly,
    ``v_a = R (i[k-1] + 2 i[k] + i[k+1]) / 4 + L' (i[k+1] - i[k-1]) / (2 dt) + K_T w_k`` with
    ``v_a`` the mean of the two held voltages, ``w_k`` the central difference of the rotor
    angle and ``L' = (R dt / 2) coth(R dt / (2 L))``: about ``L + (R dt)^2 / (12 L)``, 2.5 %
    above L at R dt / L = 0.55.
    """
    if not (l_h > 0 and r_ohm > 0 and dt > 0):
        raise ModelError(f"inductance, resistance and step must be > 0, got {l_h}, {r_ohm}, {dt}")
    half = 0.5 * r_ohm * dt
    return half / math.tanh(half / l_h)


def zoh_inductance(l_apparent_h: float, r_ohm: float, dt: float) -> float:
    """The winding inductance behind an apparent one (inverse of ``zoh_apparent_inductance``).

    ``L = R dt / (2 artanh(R dt / (2 L')))``; a held voltage makes every winding look at least
    ``R dt / 2`` inductive, so a smaller L' has no winding behind it (ModelError).
    """
    if not (r_ohm > 0 and dt > 0):
        raise ModelError(f"resistance and step must be > 0, got {r_ohm}, {dt}")
    half = 0.5 * r_ohm * dt
    if not l_apparent_h > half:
        raise ModelError(
            f"apparent inductance {l_apparent_h!r} H must exceed R dt / 2 = {half!r} H "
            "(the least a winding shows under a held voltage)"
        )
    return half / math.atanh(half / l_apparent_h)


def winding_temp_step(temp_c: float, i_a: float, dt: float, p: HypoSeaParams) -> float:
    """Advance the one-node thermal model C dT/dt = R i^2 - (T - T_amb) / R_th by dt."""
    heat_w = p.r_ohm * i_a * i_a
    t_ss = p.ambient_c + heat_w * p.thermal_r_k_per_w
    tau = p.thermal_c_j_per_k * p.thermal_r_k_per_w
    return t_ss + (temp_c - t_ss) * math.exp(-dt / tau)
