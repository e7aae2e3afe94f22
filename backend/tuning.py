"""Step-response figures for tuning a position loop: rise time, overshoot, settling.

The conventions are the control textbook's: rise time from 10 % to 90 % of the step,
overshoot as the peak beyond the target in percent of the step, settling time as the last
moment the response is outside a band (2 % of the step by default) around its target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.errors import BackendError


class TuningError(BackendError):
    """A step response cannot be measured (says why)."""


@dataclass(frozen=True, slots=True)
class StepMetrics:
    """Figures of one step response (times from the step's start, in s)."""

    rise_time_s: float
    """10 % to 90 % of the step (NaN if never reached)."""
    overshoot_pct: float
    """Peak past the target, in % of the step (0 when it never passes)."""
    settling_time_s: float
    """Last time outside the band around the target (NaN if it never settles)."""
    steady_state_error: float
    """Target minus the mean of the last 10 % of the response, in the response's units."""
    peak: float
    """Extreme value reached in the step's direction."""


def step_metrics(
    t_s: Sequence[float],
    y: Sequence[float],
    *,
    start: float,
    target: float,
    t_step_s: float | None = None,
    band: float = 0.02,
) -> StepMetrics:
    """Measure a response ``y(t)`` to a setpoint step from ``start`` to ``target``."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(y, dtype=np.float64)
    if t.shape != v.shape or t.ndim != 1 or len(t) < 3:
        raise TuningError("need matching 1-D time and value series of at least 3 samples")
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(v)):
        raise TuningError("the series hold NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        raise TuningError("times must increase strictly")
    step = target - start
    if step == 0:
        raise TuningError("start and target are equal: there is no step to measure")
    if not 0 < band < 1:
        raise TuningError(f"band must be in (0, 1), got {band}")
    t0 = t[0] if t_step_s is None else t_step_s
    keep = t >= t0
    t, v = t[keep] - t0, v[keep]
    if len(t) < 3:
        raise TuningError("fewer than 3 samples after the step")
    # Work in "fraction of the step" so that falling steps read like rising ones.
    x = (v - start) / step

    def first_time(level: float) -> float:
        above = np.nonzero(x >= level)[0]
        return float(t[above[0]]) if len(above) else math.nan

    rise = first_time(0.9) - first_time(0.1)
    peak_fraction = float(np.max(x))
    outside = np.nonzero(np.abs(x - 1.0) > band)[0]
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(x) - 1:
        settling = math.nan
    else:
        settling = float(t[outside[-1] + 1])
    tail = v[-max(1, len(v) // 10) :]
    return StepMetrics(
        rise_time_s=rise,
        overshoot_pct=max(0.0, (peak_fraction - 1.0) * 100.0),
        settling_time_s=settling,
        steady_state_error=float(target - np.mean(tail)),
        peak=start + peak_fraction * step,
    )
