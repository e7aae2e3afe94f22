"""Identification from the power balances: weighted least squares, phi = (U'QU)^-1 U'Q P.

Every balance of docs/power-balance.md is linear in the parameters that act in it, so a run of
estimates gives one regression per group (seed 000, part IV), solved in this order:

- Electrical: ``v_a = r_m i_b + l' di_c + k_t w_c`` (the winding's exact step under a held
  voltage, ``backend.hyposea.zoh_apparent_inductance``: ``i_b`` the current's 1-2-1 mean over
  neighbouring samples, ``di_c`` and ``w_c`` central differences of current and rotor angle)
  -> r_m, l' and k_t, then ``l_m = zoh_inductance(l', r_m, dt)``. Voltage form, unweighted:
  see "Electrical group" below;
- Rotor:      ``k_t dq_r i = j_r ddq_r dq_r + b_r dq_r^2 + k_e (f_e / g1) dq_r``
  -> j_r, b_r, k_e, where ``f_e = t_e / k_e`` is the spring's shape at the belief's r, p
  (``backend.hyposea.spring_torque`` is linear in k_e);
- Link:       ``-g2 k_e f_e dq_l = j_l ddq_l dq_l + b_l dq_l^2 + (m_l l_l) g sin(q_l) dq_l``
  -> j_l, b_l and the mass moment m_l l_l (only their product acts: l_l is updated at the
  belief's m_l).

Why this order separates K_T from K_e: the back-EMF makes k_t observable in the electrical
balance alone (applied voltage from PWM and supply, current, rotor speed); the rotor balance
then weighs the motor torque k_t i against the spring, which gives k_e; the link balance in
turn is scaled by k_e. A link balance alone could not, since scaling k_e, j_l, b_l and m_l l_l
together leaves it unchanged.

Electrical group: a continuous ``L di/dt`` at the sample finds the apparent ``l'``, which
exceeds the winding's L by about (R dt)^2 / (12 L) (2.5 % at the R dt / L = 0.55 of a bench
within +-25 % of the default). The 1-2-1 mean and the central differences are what the two
held steps around a sample add up to, so the regression is exact for any R dt / L; unlike a
mid-step difference, they are zero at the Nyquist frequency, where the smoother passes the
current sensor's noise. It is solved in the voltage form: the sensor's noise enters the
voltage equation with the same weight at every current, so uniform weights are the efficient
ones; the power form (each row times i, weights i^2) scattered l_m about 2.6 times as much
over noise draws (docs/power-balance.md).

Confidence intervals: filtered residuals are strongly correlated in time, so the ordinary
``sigma^2 (U'U)^-1`` is far too narrow. The covariance here is the sandwich
``N^-1 (sum_b g_b g_b') N^-1`` over contiguous blocks b of the run (``g_b = U_b' Q_b e_b``, the
block's score), which holds for any correlation shorter than a block; the quantile is Student's
t with (blocks - 1) degrees of freedom. A parameter found from an earlier one (k_t in the rotor
regression, k_e in the link one) scales with it, so its relative uncertainty is added in
quadrature.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.hyposea import ModelError, zoh_inductance
from backend.observer.errors import ObserverError
from backend.observer.kalman import Estimate, TelemetryLike
from backend.observer.params import GRAVITY_M_S2, ObserverParams
from backend.observer.smoother import smooth_run

_Z95 = 1.959963984540054
#: Length of the blocks whose scores estimate the covariance [s]: longer than the smoother's
#: kernel and the bench's slowest transients, short enough for tens of blocks in 20 s.
BLOCK_S = 0.5
#: Contiguous parts of a run for the jackknife of ``identify_run`` (5 parts of 4 s in 20 s).
GROUPS = 5
#: Relative allowance for the continuous-time model's bias on 2 kHz samples, the floor of
#: every interval: on the bench emulator with a 1 % residual-free fit, biases of up to
#: 0.4 % (b_r) and 0.1 % (m_l l_l) remain that neither the block covariance nor the
#: jackknife can see (half-sample offsets of the implicit damping).
MODEL_FLOOR = 0.005
#: Names of the parameters reported, in order.
NAMES = ("r_m", "l_m", "k_t", "j_r", "b_r", "k_e", "j_l", "b_l", "m_l*l_l")


def t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom (Cornish-Fisher,
    better than 1e-3 relative from 5 degrees of freedom on)."""
    if dof < 1:
        raise ObserverError(f"Student's t needs at least 1 degree of freedom, got {dof}")
    z = _Z95
    v = float(dof)
    return (
        z
        + (z**3 + z) / (4 * v)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * v**3)
    )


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
    electrical_lead: int = 0
    """Samples by which the electrical channels led the encoders (``identify_run``)."""

    def __getitem__(self, name: str) -> Identified:
        for item in self.parameters:
            if item.name == name:
                return item
        raise KeyError(name)


def weighted_least_squares(
    u: NDArray[np.float64],
    y: NDArray[np.float64],
    q: NDArray[np.float64] | None = None,
    *,
    block: int | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """phi = (U'QU)^-1 U'Q y with diagonal weights q; returns (phi, 95 % half widths).

    ``block`` None: independent residuals (``sigma^2 (U'QU)^-1``, normal quantile). A block
    length in samples: the block sandwich covariance of the module docstring (at least 3
    blocks), which stays honest when residuals are correlated over less than a block.
    """
    n, k = u.shape
    if n <= k:
        raise ObserverError(f"identification needs more than {k} samples, got {n}")
    w = np.ones(n) if q is None else q
    uq = u * w[:, None]
    normal = u.T @ uq
    try:
        phi = np.linalg.solve(normal, uq.T @ y)
        inverse = np.linalg.inv(normal)
    except np.linalg.LinAlgError as err:
        raise ObserverError(
            "the run does not excite these parameters (singular normal equations)"
        ) from err
    residual = y - u @ phi
    if block is None:
        sigma2 = float(residual @ (residual * w)) / (n - k)
        half = _Z95 * np.sqrt(np.maximum(np.diag(inverse) * sigma2, 0.0))
        return np.asarray(phi, dtype=np.float64), np.asarray(half, dtype=np.float64)
    blocks = n // block
    if block < 1 or blocks < 3:
        raise ObserverError(
            f"block covariance needs at least 3 blocks of {block} samples, got {n} samples: "
            "record a longer run"
        )
    scores = (uq * residual[:, None])[: blocks * block].reshape(blocks, block, k).sum(axis=1)
    # The tail shorter than a block joins the last block.
    scores[-1] += (uq * residual[:, None])[blocks * block :].sum(axis=0)
    middle = scores.T @ scores * (blocks / (blocks - 1))
    cov = inverse @ middle @ inverse
    half = t_quantile_975(blocks - 1) * np.sqrt(np.maximum(np.diag(cov), 0.0))
    return np.asarray(phi, dtype=np.float64), np.asarray(half, dtype=np.float64)


def _scaled(half: NDArray[np.float64], phi: NDArray[np.float64], rel: float) -> list[float]:
    """Half widths of parameters proportional to an earlier one known to ``rel`` (relative)."""
    return [float(math.hypot(h, abs(v) * rel)) for h, v in zip(half, phi, strict=True)]


def _solve(
    cols: NDArray[np.float64], params: ObserverParams, block: int | None, dt: float
) -> tuple[list[float], list[float]]:
    """The three regressions on estimate columns; (values, 95 % half widths) in NAMES order."""
    i, _di, v_a, w_r, a_r, t_e, _q_l, w_l, a_l, sin_q_l, i_b, di_c, w_c = cols.T
    # The spring's shape: the estimates' t_e were computed at the belief's k_e.
    f_e = t_e / params.k_e
    # Electrical, in the voltage form with the held voltage's exact regressors.
    u_el = np.column_stack([i_b, di_c, w_c])
    phi_el, half_el = weighted_least_squares(u_el, v_a, block=block)
    r_m, l_apparent, k_t = (float(v) for v in phi_el)
    if not k_t > 0:
        raise ObserverError(f"identified k_t = {k_t!r} is not positive")
    if not r_m > 0:
        raise ObserverError(f"identified r_m = {r_m!r} is not positive")
    l_m, half_l_m = _winding_inductance(l_apparent, float(half_el[1]), r_m, float(half_el[0]), dt)
    rel_k_t = float(half_el[2]) / k_t
    # Rotor, at the identified k_t
    u_rot = np.column_stack([a_r * w_r, w_r * w_r, f_e / params.g1_reduction * w_r])
    phi_rot, half_rot = weighted_least_squares(u_rot, k_t * w_r * i, block=block)
    halves_rot = _scaled(half_rot, phi_rot, rel_k_t)
    k_e = float(phi_rot[2])
    if not k_e > 0:
        raise ObserverError(f"identified k_e = {k_e!r} is not positive")
    rel_k_e = halves_rot[2] / k_e
    # Link, at the identified k_e
    y_link = -params.g2_reduction * k_e * f_e * w_l
    u_link = np.column_stack([a_l * w_l, w_l * w_l, GRAVITY_M_S2 * sin_q_l * w_l])
    phi_link, half_link = weighted_least_squares(u_link, y_link, block=block)
    halves_link = _scaled(half_link, phi_link, rel_k_e)
    values = [r_m, l_m, k_t, *map(float, phi_rot), *map(float, phi_link)]
    return values, [float(half_el[0]), half_l_m, float(half_el[2]), *halves_rot, *halves_link]


def _winding_inductance(
    l_apparent: float, half_apparent: float, r_m: float, half_r_m: float, dt: float
) -> tuple[float, float]:
    """L and its 95 % half width from the apparent inductance l' and r_m (``zoh_inductance``).

    The half width is the first-order propagation of both half widths, added (their errors
    may be correlated; r_m's share is small, since L depends on it only through (R dt)^2).
    """
    try:
        l_m = zoh_inductance(l_apparent, r_m, dt)
        step_l = 1e-6 * l_apparent
        step_r = 1e-6 * r_m
        d_l = (
            zoh_inductance(l_apparent + step_l, r_m, dt)
            - zoh_inductance(l_apparent - step_l, r_m, dt)
        ) / (2 * step_l)
        d_r = (
            zoh_inductance(l_apparent, r_m + step_r, dt)
            - zoh_inductance(l_apparent, r_m - step_r, dt)
        ) / (2 * step_r)
    except ModelError as err:
        raise ObserverError(f"no winding inductance fits the run: {err}") from err
    return l_m, abs(d_l) * half_apparent + abs(d_r) * half_r_m


def _sample_step(times: NDArray[np.float64]) -> float:
    """The estimates' sample time [s]: the commonest step between consecutive ones."""
    steps = np.diff(times)
    steps = steps[steps > 0]
    if not len(steps):
        raise ObserverError("the estimates' times do not advance: no sample time")
    return float(np.median(steps))


def _electrical_columns(
    estimates: Sequence[Estimate], dt: float
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Rows with a neighbour on either side (one sample apart), and their columns
    ``i_b, di_c, w_c`` (the 1-2-1 mean of the current, central differences of current and
    rotor angle): the regressors of the held voltage's exact step (module docstring)."""
    cols = np.array([(e.time_s, e.i_m, e.q_r) for e in estimates], dtype=np.float64)
    t, i, q_r = cols.T
    inner = np.zeros(len(t), dtype=bool)
    # A segment boundary (a recording cut where frames were lost) is a step other than dt.
    joined = np.abs(np.diff(t) - dt) <= 0.25 * dt
    inner[1:-1] = joined[:-1] & joined[1:]
    i_b = 0.25 * (i[:-2] + 2.0 * i[1:-1] + i[2:])
    di_c = (i[2:] - i[:-2]) / (2.0 * dt)
    w_c = (q_r[2:] - q_r[:-2]) / (2.0 * dt)
    out = np.zeros((len(t), 3))
    out[1:-1] = np.column_stack([i_b, di_c, w_c])
    return inner, out


def identify(
    estimates: Sequence[Estimate],
    params: ObserverParams,
    *,
    block: int | None = None,
    groups: int = 0,
    dt: float | None = None,
) -> Identification:
    """Identify electrical, rotor, spring and link parameters from a run of estimates.

    ``block``: see ``weighted_least_squares``; None treats the samples as independent (only
    right for white residuals). ``groups`` >= 3 also runs a delete-one-group jackknife over
    that many contiguous parts of the run: a model error that depends on the excitation
    (which changes along a chirp) makes the parts disagree, and each interval is widened to
    cover that disagreement (``t`` quantile at groups - 1 degrees of freedom).

    ``dt``: the sample time [s] (default: the estimates' commonest time step). The
    electrical regression pairs each estimate with its neighbours, so the first and last
    estimate of each unbroken run (consecutive times ``dt`` apart) are left out.

    Assumes one estimate per firmware tick: the held-voltage step of the electrical
    regression is exact only when consecutive samples are consecutive ticks of the board's
    control loop, each holding its own voltage (BCast Per 1). Frames every N > 1 ticks
    average N held voltages into one sample and give a wrong l_m (about 5 % at 1 ms frames
    of a 2 kHz board, docs/power-balance.md); ``console.recording.identify_recording``
    refuses such recordings.
    """
    if len(estimates) < 10:
        raise ObserverError(f"identification needs a run of estimates, got {len(estimates)}")
    if dt is None:
        dt = _sample_step(np.array([e.time_s for e in estimates], dtype=np.float64))
    if not (math.isfinite(dt) and dt > 0):
        raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
    inner, electrical = _electrical_columns(estimates, dt)
    rows = int(np.count_nonzero(inner))
    if groups and not 3 <= groups <= rows // 10:
        raise ObserverError(f"groups must be 0 or in 3..{rows // 10}, got {groups}")
    cols = np.array(
        [(e.i_m, e.di_m, e.v_a, e.dq_r, e.ddq_r, e.t_e, e.q_l, e.dq_l, e.ddq_l) for e in estimates]
    )
    # sin(q_l) as the estimates' t_g has it (a smoothed sine, not the sine of the mean).
    mgl = params.m_l * params.l_l * GRAVITY_M_S2
    t_g = np.array([e.t_g for e in estimates])
    sin_q_l = t_g / mgl if mgl > 0 else np.sin(cols[:, 6])
    cols = np.column_stack([cols, sin_q_l, electrical])[inner]
    if len(cols) < 10:
        raise ObserverError(
            f"only {len(cols)} estimates have both neighbours {dt} s apart; identification "
            "needs at least 10: give a run of consecutive samples every dt"
        )
    values, halves = _solve(cols, params, block, dt)
    if groups:
        edges = np.linspace(0, len(cols), groups + 1).round().astype(int)
        drops = np.array(
            [
                _solve(np.concatenate([cols[: edges[g]], cols[edges[g + 1] :]]), params, block, dt)[
                    0
                ]
                for g in range(groups)
            ]
        )
        spread = np.sqrt((groups - 1) / groups * np.sum((drops - drops.mean(0)) ** 2, axis=0))
        jack = t_quantile_975(groups - 1) * spread
        halves = [max(h, float(j)) for h, j in zip(halves, jack, strict=True)]
    # The continuous model on sampled data has biases that no spread of the data shows.
    halves = [max(h, MODEL_FLOOR * abs(v)) for h, v in zip(halves, values, strict=True)]
    found = tuple(Identified(n, v, h) for n, v, h in zip(NAMES, values, halves, strict=True))
    changes = {n: max(v, 0.0) for n, v in zip(NAMES[:-1], values[:-1], strict=True)}
    for name in ("r_m", "l_m", "k_t", "k_e"):
        if not changes[name] > 0:
            raise ObserverError(f"identified {name} = {changes[name]!r} is not positive")
    changes["l_l"] = max(values[-1], 0.0) / params.m_l if params.m_l > 0 else params.l_l
    return Identification(found, params.with_changes(**changes), len(cols))


#: Sample offsets of the electrical channels tried by ``identify_run``.
LEADS = (-1, 0, 1)


def _electrical_misfit(estimates: Sequence[Estimate], dt: float) -> float:
    """Relative residual of the electrical balance (voltage form) of a run of estimates."""
    inner, electrical = _electrical_columns(estimates, dt)
    v_a = np.array([e.v_a for e in estimates], dtype=np.float64)[inner]
    u = electrical[inner]
    phi, *_ = np.linalg.lstsq(u, v_a, rcond=None)
    residual = v_a - u @ phi
    return math.sqrt(float(np.mean(residual**2)) / max(float(np.mean(v_a**2)), 1e-300))


def identify_run(
    frames: Sequence[TelemetryLike] | Sequence[Sequence[TelemetryLike]],
    dt: float,
    params: ObserverParams,
    *,
    max_iterations: int = 5,
    tolerance: float = 1e-6,
    skip_s: float = 0.5,
    block_s: float = BLOCK_S,
    leads: Sequence[int] = LEADS,
    groups: int = GROUPS,
) -> Identification:
    """Smooth a recorded run, identify, and repeat with the new belief until it settles.

    ``frames`` is one run of frames every ``dt`` seconds, or several such segments (a
    recording cut where frames were lost: each segment is smoothed on its own). ``skip_s``
    drops the start of each segment (the board arming, the smoother's edge).

    The sample alignment of the electrical channels to the encoders is found from the data:
    of ``leads`` (see ``smooth_run``'s ``electrical_lead``), the one whose electrical balance
    leaves the smallest residual (a wrong alignment leaves ``k_t dt ddq_r`` unexplained).

    The smoother's kinematic model does not depend on the belief, but the spring's shape
    (r, p), the link angle (g1, g2, offsets) and the smoothed torques do, so the loop
    re-smooths with each new belief (the seed's "iterated with smoothing") and stops when the
    belief stops changing.
    """
    if max_iterations < 1:
        raise ObserverError(f"max_iterations must be at least 1, got {max_iterations}")
    if not (math.isfinite(block_s) and block_s > 0):
        raise ObserverError(f"block_s must be a time > 0 s, got {block_s!r}")
    if not leads:
        raise ObserverError("leads must name at least one sample offset")
    segments = _segments(frames)
    block = max(1, round(block_s / dt))

    def estimates_of(belief: ObserverParams, lead: int) -> list[Estimate]:
        out: list[Estimate] = []
        for segment in segments:
            smoothed = smooth_run(segment, dt, belief, electrical_lead=lead)
            out += [e for e in smoothed if e.time_s >= skip_s]
        if len(out) < 10:
            raise ObserverError(f"{len(out)} estimates after skipping {skip_s} s: too short")
        return out

    runs = {lead: estimates_of(params, lead) for lead in leads}
    lead = min(runs, key=lambda k: _electrical_misfit(runs[k], dt))
    estimates = runs[lead]
    belief = params
    result: Identification | None = None
    passes = 0
    while passes < max_iterations:
        passes += 1
        if passes > 1:
            estimates = estimates_of(belief, lead)
        result = identify(estimates, belief, block=block, groups=groups, dt=dt)
        old = np.array(list(belief.as_dict().values()), dtype=np.float64)
        new = np.array(list(result.params.as_dict().values()), dtype=np.float64)
        belief = result.params
        if np.all(np.abs(new - old) <= tolerance * np.maximum(np.abs(old), 1e-12)):
            break
    assert result is not None  # max_iterations >= 1
    return Identification(result.parameters, result.params, result.samples, passes, lead)


def _segments(
    frames: Sequence[TelemetryLike] | Sequence[Sequence[TelemetryLike]],
) -> list[Sequence[TelemetryLike]]:
    if len(frames) and isinstance(frames[0], Sequence):
        return list(frames)  # type: ignore[arg-type]
    return [frames]  # type: ignore[list-item]


__all__ = [
    "NAMES",
    "Identification",
    "Identified",
    "identify",
    "identify_run",
    "t_quantile_975",
    "weighted_least_squares",
    "zoh_inductance",
]
