"""Identification from the power balances: weighted least squares, phi = (U'QU)^-1 U'Q P.

Every balance of docs/power-balance.md is linear in the parameters that act in it, so a run of
estimates gives one regression per group (seed 000, part IV):

- Electrical: ``v_a i = r_m i^2 + l_m i di + k_t dq_r i``                -> r_m, l_m, k_t
- Rotor:      ``k_t dq_r i - (t_e / g1) dq_r = j_r ddq_r dq_r + b_r dq_r^2`` -> j_r, b_r
- Link:       ``-g2 t_e dq_l = j_l ddq_l dq_l + b_l dq_l^2 + (m_l l_l) g sin(q_l) dq_l``
  -> j_l, b_l and the mass moment m_l l_l (only their product acts: l_l is updated at the
  belief's m_l).

The rotor regression uses the k_t found by the electrical one (the torque constant is the EMF
constant). The spring's k_e, r, p are not identified here (the Spring balance closes by
construction when the link follows from the deflection). Confidence intervals are 95 % under
independent residuals; the samples of a filtered run are correlated, so read them as a lower
bound on the uncertainty.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.observer.errors import ObserverError
from backend.observer.kalman import Estimate, TelemetryLike
from backend.observer.params import GRAVITY_M_S2, ObserverParams
from backend.observer.smoother import smooth_run

_Z95 = 1.959963984540054


@dataclass(frozen=True, slots=True)
class Identified:
    """One identified parameter."""

    name: str
    """An ``ObserverParams`` name, or "m_l*l_l" for the link's mass moment."""
    value: float
    half_width_95: float
    """Half width of the 95 % confidence interval (same unit as the value)."""

    @property
    def interval(self) -> tuple[float, float]:
        """The 95 % confidence interval."""
        return self.value - self.half_width_95, self.value + self.half_width_95


@dataclass(frozen=True, slots=True)
class Identification:
    """The result of ``identify``: every parameter and the updated belief."""

    parameters: tuple[Identified, ...]
    params: ObserverParams
    """The input belief with the identified values substituted."""
    samples: int
    iterations: int = 1
    """Smoothing and identification passes until the belief stopped changing."""

    def __getitem__(self, name: str) -> Identified:
        for item in self.parameters:
            if item.name == name:
                return item
        raise KeyError(name)


def weighted_least_squares(
    u: NDArray[np.float64], y: NDArray[np.float64], q: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """phi = (U'QU)^-1 U'Q y with diagonal weights q; returns (phi, 95 % half widths)."""
    n, k = u.shape
    if n <= k:
        raise ObserverError(f"identification needs more than {k} samples, got {n}")
    w = np.ones(n) if q is None else q
    uq = u * w[:, None]
    normal = u.T @ uq
    try:
        phi = np.linalg.solve(normal, uq.T @ y)
        cov = np.linalg.inv(normal)
    except np.linalg.LinAlgError as err:
        raise ObserverError(
            "the run does not excite these parameters (singular normal equations)"
        ) from err
    residual = y - u @ phi
    sigma2 = float(residual @ (residual * w)) / (n - k)
    half = _Z95 * np.sqrt(np.maximum(np.diag(cov) * sigma2, 0.0))
    return np.asarray(phi, dtype=np.float64), np.asarray(half, dtype=np.float64)


def identify(estimates: Sequence[Estimate], params: ObserverParams) -> Identification:
    """Identify electrical, rotor and link parameters from a run of estimates."""
    if len(estimates) < 10:
        raise ObserverError(f"identification needs a run of estimates, got {len(estimates)}")
    cols = np.array(
        [(e.i_m, e.di_m, e.v_a, e.dq_r, e.ddq_r, e.t_e, e.q_l, e.dq_l, e.ddq_l) for e in estimates]
    )
    i, di, v_a, w_r, a_r, t_e, q_l, w_l, a_l = cols.T
    # Electrical
    u_el = np.column_stack([i * i, i * di, w_r * i])
    phi_el, half_el = weighted_least_squares(u_el, v_a * i)
    k_t = float(phi_el[2])
    # Rotor, at the identified k_t
    y_rot = k_t * w_r * i - t_e / params.g1_reduction * w_r
    phi_rot, half_rot = weighted_least_squares(np.column_stack([a_r * w_r, w_r * w_r]), y_rot)
    # Link
    y_link = -params.g2_reduction * t_e * w_l
    u_link = np.column_stack([a_l * w_l, w_l * w_l, GRAVITY_M_S2 * np.sin(q_l) * w_l])
    phi_link, half_link = weighted_least_squares(u_link, y_link)
    names = ("r_m", "l_m", "k_t", "j_r", "b_r", "j_l", "b_l", "m_l*l_l")
    values = [*phi_el, *phi_rot, *phi_link]
    halves = [*half_el, *half_rot, *half_link]
    found = tuple(
        Identified(n, float(v), float(h)) for n, v, h in zip(names, values, halves, strict=True)
    )
    changes = {n: max(float(v), 0.0) for n, v in zip(names[:-1], values[:-1], strict=True)}
    for name in ("r_m", "l_m", "k_t"):
        if not changes[name] > 0:
            raise ObserverError(f"identified {name} = {changes[name]!r} is not positive")
    changes["l_l"] = max(float(values[-1]), 0.0) / params.m_l if params.m_l > 0 else params.l_l
    return Identification(found, params.with_changes(**changes), len(estimates))


def identify_run(
    frames: Sequence[TelemetryLike],
    dt: float,
    params: ObserverParams,
    *,
    max_iterations: int = 5,
    tolerance: float = 1e-6,
    skip_s: float = 0.5,
) -> Identification:
    """Smooth a recorded run, identify, and repeat with the new belief until it settles.

    ``skip_s`` drops the start of the run (the board arming, the filter's edge). With the
    kinematic smoother the estimates do not depend on the belief, so the second pass only
    confirms the first; the loop is the seed's "iterated with smoothing" for smoothers that do.
    """
    if max_iterations < 1:
        raise ObserverError(f"max_iterations must be at least 1, got {max_iterations}")
    belief = params
    result: Identification | None = None
    for iteration in range(1, max_iterations + 1):
        estimates = [e for e in smooth_run(frames, dt, belief) if e.time_s >= skip_s]
        result = identify(estimates, belief)
        old = np.array(list(belief.as_dict().values()), dtype=np.float64)
        new = np.array(list(result.params.as_dict().values()), dtype=np.float64)
        belief = result.params
        if np.all(np.abs(new - old) <= tolerance * np.maximum(np.abs(old), 1e-12)):
            return Identification(result.parameters, result.params, result.samples, iteration)
    assert result is not None  # max_iterations >= 1
    return Identification(result.parameters, result.params, result.samples, max_iterations)


__all__ = [
    "Identification",
    "Identified",
    "identify",
    "identify_run",
    "weighted_least_squares",
]
