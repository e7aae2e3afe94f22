"""Pieces of the Kalman filter and of identification against independent answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.observer import ObserverError, ObserverTuning
from backend.observer.identify import (
    t_quantile_975,
    weighted_least_squares,
    zoh_inductance,
)
from backend.observer.kalman import steady_gain


def _riccati_gain(dt: float, bandwidth_hz: float) -> np.ndarray:
    """The textbook way: iterate predict and update until the gain stops changing."""
    f = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    s = (2 * math.pi * bandwidth_hz) ** 6 * dt
    q = s * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    p = np.eye(3)
    gain = np.zeros(3)
    for _ in range(100_000):
        pp = f @ p @ f.T + q
        new = pp[:, 0] / (pp[0, 0] + 1.0)
        p = pp - np.outer(new, pp[0, :])
        if np.allclose(new, gain, rtol=1e-14, atol=0.0):
            break
        gain = new
    return gain


@pytest.mark.parametrize(("dt", "bandwidth_hz"), [(5e-4, 15.0), (1e-3, 25.0), (5e-4, 60.0)])
def test_doubling_gives_the_riccati_gain(dt: float, bandwidth_hz: float) -> None:
    assert steady_gain(dt, bandwidth_hz) == pytest.approx(
        tuple(_riccati_gain(dt, bandwidth_hz)), rel=1e-9
    )


def test_tuning_refuses_bad_alignment_and_output_stage() -> None:
    assert ObserverTuning().method == "kalman"
    with pytest.raises(ObserverError, match="electrical_lead must be 0 or 1"):
        ObserverTuning(electrical_lead=2)
    with pytest.raises(ObserverError, match="output_hz"):
        ObserverTuning(output_hz=0.0)


def test_t_quantiles_match_the_tables() -> None:
    # Student's t, two-sided 95 %: 5 -> 2.571, 10 -> 2.228, 30 -> 2.042, large -> 1.960.
    for dof, table in ((5, 2.5706), (10, 2.2281), (30, 2.0423), (10_000, 1.9602)):
        assert t_quantile_975(dof) == pytest.approx(table, rel=2e-3)
    with pytest.raises(ObserverError, match="degree of freedom"):
        t_quantile_975(0)


def test_zero_order_hold_inductance_inverts_its_bias() -> None:
    r_m, dt = 1.2, 5e-4
    for l_m in (1e-3, 1.4e-3, 3e-3):
        l_eff = l_m + (r_m * dt) ** 2 / (12 * l_m)
        assert zoh_inductance(l_eff, r_m, dt) == pytest.approx(l_m, rel=1e-12)


def test_block_intervals_stay_honest_on_correlated_residuals() -> None:
    """Correlated noise (AR(1), 0.99 per sample): independent-sample intervals cover the
    truth far less than 95 % of the time; the block sandwich (blocks a few correlation
    times long) covers it about 95 % (each parameter counted on its own)."""
    rng = np.random.default_rng(7)
    n, truth = 4000, np.array([1.0, -0.5])
    naive = blocked = 0
    runs = 200
    for _ in range(runs):
        t = np.arange(n) / n
        u = np.column_stack([np.sin(2 * np.pi * 3 * t), np.cos(2 * np.pi * 7 * t) + 0.2])
        e = np.empty(n)
        e[0] = rng.normal()
        for k in range(1, n):
            e[k] = 0.99 * e[k - 1] + rng.normal() * math.sqrt(1 - 0.99**2)
        y = u @ truth + 0.1 * e
        phi, half = weighted_least_squares(u, y)
        naive += int(np.sum(np.abs(phi - truth) <= half))
        phi, half = weighted_least_squares(u, y, block=400)
        blocked += int(np.sum(np.abs(phi - truth) <= half))
    assert naive / (2 * runs) < 0.6
    assert blocked / (2 * runs) > 0.88
