"""Power terms of one HypoSEA and the balances they must close (docs/power-balance.md).

Every term is a power in W with a fixed direction: the source side of each group gives it,
the sink side takes it. The chain is supply -> winding -> rotor -> spring -> link:

- Electrical: ``P_s = P_R + P_L + P_m``
- Rotor:      ``P_m = P_r + P_fr + P_er``
- Spring:     ``P_er = P_el + P_e``
- Link:       ``P_el = P_l + P_fl + P_g + P_ext``

Each group error is its left side minus its right side (power that came in but the model
cannot place); the Total error is their sum, ``P_s - (P_R + P_L + P_fr + P_fl + P_r + P_l +
P_g + P_e + P_ext)``, the supply power not accounted for anywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from backend.observer.kalman import Estimate
from backend.observer.params import ObserverParams
from drivers.frozen import quick_constructor


@dataclass(frozen=True, slots=True)
class PowerTerms:
    """The panel's 13 power terms and 5 balances of one estimate [W]."""

    p_s: float
    """Supply work v_a i_m: electrical power into the motor (negative when regenerating)."""
    p_r_res: float
    """Resistance R_m i_m^2: heat in the winding (>= 0)."""
    p_l_ind: float
    """Inductance L_m i_m di_m: rate of change of the winding's magnetic energy."""
    p_m: float
    """EMF work K_T dq_r i_m: electrical power turned into rotor torque times speed."""
    p_r: float
    """Rotor inertia J_r ddq_r dq_r: rate of change of the rotor's kinetic energy."""
    p_fr: float
    """Rotor friction b_r dq_r^2 (>= 0)."""
    p_er: float
    """Rotor elastic (t_e / g1) dq_r: power the rotor pushes into the spring."""
    p_el: float
    """Link elastic (-g2 t_e) dq_l: power the spring pushes into the link."""
    p_fl: float
    """Link friction b_l dq_l^2 (>= 0)."""
    p_g: float
    """Gravity t_g dq_l: rate of change of the link's potential energy."""
    p_l: float
    """Link inertia J_l ddq_l dq_l: rate of change of the link's kinetic energy."""
    p_e: float
    """Elastic t_e dq_e: rate of change of the spring's energy (backend.hyposea)."""
    p_ext: float
    """External -t_ext dq_l: power the link gives to its surroundings."""
    electrical: float
    """Electrical error P_s - P_R - P_L - P_m."""
    rotor: float
    """Rotor error P_m - P_r - P_fr - P_er."""
    spring: float
    """Spring error P_er - P_el - P_e."""
    link: float
    """Link error P_el - P_l - P_fl - P_g - P_ext."""
    total: float
    """Total error: the sum of the four group errors."""

    @property
    def group_flows(self) -> tuple[float, float, float, float]:
        """The power through each group (its source side): P_s, P_m, P_er, P_el."""
        return self.p_s, self.p_m, self.p_er, self.p_el


_new_power_terms = quick_constructor(PowerTerms)  # one per frame (drivers.frozen)


def power_terms(est: Estimate, params: ObserverParams) -> PowerTerms:
    """All power terms and balances of ``est`` under the belief ``params``."""
    p = params
    i = est.i_m
    w_r = est.dq_r
    w_l = est.dq_l
    p_s = est.v_a * i
    p_r_res = p.r_m * i * i
    p_l_ind = p.l_m * i * est.di_m
    p_m = p.k_t * w_r * i
    p_r = p.j_r * est.ddq_r * w_r
    p_fr = p.b_r * w_r * w_r
    p_er = est.t_e / p.g1_reduction * w_r
    p_el = -p.g2_reduction * est.t_e * w_l
    p_fl = p.b_l * w_l * w_l
    p_g = est.t_g * w_l
    p_l = p.j_l * est.ddq_l * w_l
    p_e = est.t_e * est.dq_e
    p_ext = -est.t_ext * w_l
    electrical = p_s - p_r_res - p_l_ind - p_m
    rotor = p_m - p_r - p_fr - p_er
    spring = p_er - p_el - p_e
    link = p_el - p_l - p_fl - p_g - p_ext
    return _new_power_terms(
        p_s,
        p_r_res,
        p_l_ind,
        p_m,
        p_r,
        p_fr,
        p_er,
        p_el,
        p_fl,
        p_g,
        p_l,
        p_e,
        p_ext,
        electrical,
        rotor,
        spring,
        link,
        electrical + rotor + spring + link,
    )


@dataclass(frozen=True, slots=True)
class Closure:
    """How well a run's balances close: mean |error| over mean |power through the group|."""

    total: float
    """Total error over the supply power P_s."""
    electrical: float
    """Electrical error over P_s."""
    rotor: float
    """Rotor error over the EMF work P_m."""
    spring: float
    """Spring error over the rotor elastic power P_er."""
    link: float
    """Link error over the link elastic power P_el."""
    mean_p_s: float
    """Mean |P_s| [W]: how much the run excited the actuator."""


def balance_closure(terms: Sequence[PowerTerms]) -> Closure:
    """The closure ratios of a run (NaN where a group carried no power)."""

    def mean(name: str) -> float:
        return sum(abs(getattr(t, name)) for t in terms) / len(terms) if terms else math.nan

    def ratio(error: str, through: str) -> float:
        flow = mean(through)
        return mean(error) / flow if flow > 0 else math.nan

    return Closure(
        total=ratio("total", "p_s"),
        electrical=ratio("electrical", "p_s"),
        rotor=ratio("rotor", "p_m"),
        spring=ratio("spring", "p_er"),
        link=ratio("link", "p_el"),
        mean_p_s=mean("p_s"),
    )
