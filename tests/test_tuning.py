"""Step-response figures against responses whose figures are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.tuning import TuningError, step_metrics


def second_order(zeta: float, wn: float, t: np.ndarray) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta**2)


def test_underdamped_second_order_matches_the_textbook() -> None:
    zeta, wn = 0.3, 20.0
    t = np.linspace(0, 2, 20_001)
    m = step_metrics(t, 5 + 2 * second_order(zeta, wn, t), start=5, target=7)
    assert m.overshoot_pct == pytest.approx(
        100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-3
    )
    assert m.settling_time_s == pytest.approx(4 / (zeta * wn), rel=0.25)  # the 2 % rule of thumb
    assert m.steady_state_error == pytest.approx(0, abs=1e-3)


def test_first_order_rise_time_and_falling_steps() -> None:
    tau = 0.1
    t = np.linspace(0, 1, 10_001)
    rising = step_metrics(t, 1 - np.exp(-t / tau), start=0, target=1)
    assert rising.rise_time_s == pytest.approx(tau * math.log(9), rel=1e-3)
    assert rising.overshoot_pct == 0
    falling = step_metrics(t, 1 - (1 - np.exp(-t / tau)), start=1, target=0)
    assert falling.rise_time_s == pytest.approx(rising.rise_time_s)
    assert falling.peak == pytest.approx(0, abs=1e-3)


def test_a_response_that_never_settles_says_so() -> None:
    t = np.linspace(0, 1, 1000)
    m = step_metrics(t, 0.5 * np.ones_like(t), start=0, target=1)
    assert math.isnan(m.rise_time_s) and math.isnan(m.settling_time_s)
    assert m.steady_state_error == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("t", "y", "start", "target", "says"),
    [
        ([0, 1, 2], [0, 1], 0, 1, "matching"),
        ([0, 1, 1], [0, 1, 1], 0, 1, "increase"),
        ([0, 1, 2], [0, math.nan, 1], 0, 1, "NaN"),
        ([0, 1, 2], [0, 1, 1], 1, 1, "no step"),
    ],
)
def test_bad_series_are_refused(t, y, start, target, says) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(TuningError, match=says):
        step_metrics(t, y, start=start, target=target)
