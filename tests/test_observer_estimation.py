"""Pieces of the Kalman filter and of identification against independent answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.hyposea import (
    HypoSeaParams,
    ModelError,
    motor_current_step,
    zoh_apparent_inductance,
    zoh_inductance,
)
from backend.observer import ObserverError, ObserverTuning
from backend.observer.identify import t_quantile_975, weighted_least_squares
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


@pytest.mark.parametrize("l_m", [7e-4, 1.4e-3, 3e-3])
def test_the_held_voltage_step_is_what_the_electrical_regressors_say(l_m: float) -> None:
    """The emulator's exact winding step (``motor_current_step``) satisfies, at every sample,
    the electrical regression of ``backend.observer.identify`` with the apparent inductance
    (R dt / L up to 0.86 here), and ``zoh_inductance`` gives back the winding's L."""
    r_m, k_t, dt = 1.2, 0.3, 5e-4
    sea = HypoSeaParams(r_ohm=r_m, l_h=l_m, k_t_nm_per_a=k_t)
    rng = np.random.default_rng(3)
    n = 400
    volts = rng.uniform(-20, 20, n)  # any held voltages: a step response at every sample
    angle = np.cumsum(rng.uniform(-40, 40, n + 1)) * dt
    current = [0.3]
    for k in range(n):
        current.append(
            motor_current_step(current[-1], volts[k], (angle[k + 1] - angle[k]) / dt, dt, sea)
        )
    i = np.array(current)
    v_a = 0.5 * (volts[:-1] + volts[1:])  # samples 1 .. n-1
    i_b = 0.25 * (i[:-2] + 2 * i[1:-1] + i[2:])[: n - 1]
    di_c = ((i[2:] - i[:-2]) / (2 * dt))[: n - 1]
    w_c = ((angle[2:] - angle[:-2]) / (2 * dt))[: n - 1]
    l_apparent = zoh_apparent_inductance(l_m, r_m, dt)
    residual = v_a - (r_m * i_b + l_apparent * di_c + k_t * w_c)
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(v_a))
    # The continuous model's L would be wrong by about (R dt)^2 / (12 L^2).
    x = r_m * dt / l_m
    assert l_apparent / l_m - 1 == pytest.approx(x * x / 12, rel=0.05)
    assert zoh_inductance(l_apparent, r_m, dt) == pytest.approx(l_m, rel=1e-12)
    with pytest.raises(ModelError, match="must exceed R dt / 2"):
        zoh_inductance(0.4 * r_m * dt, r_m, dt)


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
