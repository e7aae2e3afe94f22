"""Joint torque to rotor setpoint for the per-tick path: the HypoSEA torque loop of
``backend.control.sea`` with the spring's peak found once, not on every call.

``backend.control.sea.rotor_setpoint`` bisects for the peak of the hypocycloid curve each
time (a few hundred evaluations); at 1 kHz on two joints that is a fifth of the controller's
budget. Here a table of the curve below its reachable torque gives a first guess that Newton
steps refine to within a count of the board (1e-5 rad) below 99 % of the reachable torque;
on the last percent the curve is nearly flat and the two may differ by a few hundredths of a
radian for the same torque. Same formulas (``backend.hyposea``), same saturation rule
(``SATURATION_FRACTION`` of the reachable torque).
"""

from __future__ import annotations

import math

import numpy as np

from backend.control.sea import (
    RAD_PER_COUNT,
    SATURATION_FRACTION,
    reachable_torque_nm,
    spring_peak,
)
from backend.hyposea import HypoSeaParams, spring_stiffness, spring_torque

_TABLE = 256


class SeaTorqueMap:
    """Desired joint torque at link angle q_l -> rotor setpoint in board counts."""

    __slots__ = ("_k", "_n", "_p", "_q", "_r", "_tau", "q_max_rad", "tau_max_nm")

    def __init__(self, params: HypoSeaParams) -> None:
        self._k, self._r, self._p = params.spring_k_n_per_m, params.spring_r_m, params.pretension_m
        self._n = params.gear_ratio
        self.tau_max_nm = reachable_torque_nm(params)
        """Largest |torque| the spring gives (peak or deflection limit)."""
        self.q_max_rad = min(spring_peak(params).deflection_rad, params.max_deflection_rad)
        """Deflection of that torque."""
        self._q = np.linspace(0.0, self.q_max_rad, _TABLE)
        self._tau = np.array([spring_torque(q, self._k, self._r, self._p) for q in self._q])

    def deflection_rad(self, tau_nm: float) -> float:
        """q_e with tau_e(q_e) = tau_nm, clamped just below the reachable torque; odd."""
        target = min(abs(tau_nm), SATURATION_FRACTION * self.tau_max_nm)
        q = float(np.interp(target, self._tau, self._q))
        k, r, p = self._k, self._r, self._p
        for _ in range(8):  # two suffice except on the flat top of the curve
            error = spring_torque(q, k, r, p) - target
            slope = spring_stiffness(q, k, r, p)
            if abs(error) < 1e-9 * self.tau_max_nm or slope <= 0.0:
                break
            q = min(max(q - error / slope, 0.0), self.q_max_rad)
        return math.copysign(q, tau_nm)

    def rotor_counts(self, tau_nm: float, link_rad: float) -> int:
        """q_r = N (q_l + q_e) in counts of 1e-5 rad."""
        return round(self._n * (link_rad + self.deflection_rad(tau_nm)) / RAD_PER_COUNT)
