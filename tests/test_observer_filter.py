"""The real-time observer on synthetic frames: exact signals, known answers."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest

from backend.hyposea import spring_torque
from backend.observer import (
    HypoSeaObserver,
    ObserverError,
    ObserverParams,
    ObserverTuning,
    power_terms,
)
from backend.observer.kalman import _gain_near, steady_gain
from backend.observer.params import GRAVITY_M_S2

DT = 0.0005
PARAMS = ObserverParams(deflection_offset=-23, r_m=1.2, l_m=0.0014, j_r=2.5e-5, j_l=0.19)


@dataclass(frozen=True, slots=True)
class Frame:
    """The telemetry fields the observer reads, in wire units."""

    position: int
    deflection: int
    twin_pos: int
    real_current_ma: int
    v_supply_mv: int
    pwm: int


def still(q_r: float, q_e: float, i: float = 0.0, v_s: float = 25.6, duty: float = 0.0) -> Frame:
    q_l = q_r / PARAMS.g1_reduction - q_e
    return Frame(
        round(q_r * 1e5),
        round(q_e * 1e5) + PARAMS.deflection_offset,
        round(q_l * 1e5),
        round(i * 1e3),
        round(v_s * 1e3),
        round(duty * 1e4),
    )


@pytest.mark.parametrize("method", ["consistent", "kalman"])
def test_constant_inputs_give_exact_values_and_zero_rates(method: str) -> None:
    obs = HypoSeaObserver(PARAMS, ObserverTuning(method=method))
    frame = still(q_r=3.4, q_e=0.2, i=1.5, duty=0.25)
    for _ in range(4000):  # 2 s: ten time constants of t_ext
        est = obs.update(frame, DT)
    assert est.settled
    assert est.q_r == pytest.approx(3.4, abs=1e-9)
    assert est.q_e == pytest.approx(0.2, abs=1e-9)
    assert est.q_l == pytest.approx(3.4 / 17 - 0.2, abs=1e-9)
    assert est.i_m == pytest.approx(1.5) and est.v_s == pytest.approx(25.6)
    assert est.v_a == pytest.approx(0.25 * 25.6)
    for rate in (est.dq_r, est.ddq_r, est.dq_l, est.ddq_l, est.dq_e, est.di_m):
        assert abs(rate) < 1e-6
    assert est.t_e == pytest.approx(spring_torque(0.2, PARAMS.k_e, PARAMS.r, PARAMS.p))
    t_g = PARAMS.m_l * GRAVITY_M_S2 * PARAMS.l_l * math.sin(est.q_l)
    assert est.t_g == pytest.approx(t_g)
    # Held still against gravity and the spring, the residual is the torque that holds it.
    assert est.t_ext == pytest.approx(t_g - est.t_e, rel=0.05)


def test_first_frame_and_reset() -> None:
    obs = HypoSeaObserver(PARAMS)
    est = obs.update(still(1.0, 0.0), DT)
    assert (est.time_s, est.settled, est.q_r, est.dq_r) == (0.0, False, 1.0, 0.0)
    obs.update(still(1.0, 0.0), DT)
    assert obs.estimate is not None and obs.estimate.time_s == DT
    obs.reset()
    assert obs.estimate is None
    assert obs.update(still(2.0, 0.0), DT).q_r == 2.0


def test_twin_encoder_as_link_source() -> None:
    tuning = ObserverTuning(link_from_deflection=False)
    frame = still(1.7, 0.05)
    frame = Frame(frame.position, frame.deflection, 12_345, 0, 25_600, 0)
    obs = HypoSeaObserver(PARAMS, tuning)
    for _ in range(200):
        est = obs.update(frame, DT)
    assert est.q_l == pytest.approx(0.12345)


def sine_run(params: ObserverParams, seconds: float = 2.0) -> list[object]:
    """Frames of a motor obeying L di/dt + R i + K_T w = v exactly (the truth is PARAMS)."""
    w0 = 2 * math.pi * 2.0
    a_r = 3.0
    terms = []
    obs = HypoSeaObserver(params)
    for k in range(round(seconds / DT)):
        t = k * DT

        def current(t: float) -> float:
            return 2.0 * math.sin(w0 * t + 0.7) + 0.5

        def voltage(t: float) -> float:
            i = current(t)
            di = 2.0 * w0 * math.cos(w0 * t + 0.7)
            w = a_r * w0 * math.cos(w0 * t)
            return PARAMS.r_m * i + PARAMS.l_m * di + PARAMS.k_t * w

        q_r = a_r * math.sin(w0 * t)
        frame = Frame(
            round(q_r * 1e5),
            PARAMS.deflection_offset,
            round(q_r / 17 * 1e5),
            round(current(t) * 1e3),
            25_600,
            # The duty applied from this sample on: centred on the next half step.
            round(voltage(t + DT / 2) / 25.6 * 1e4),
        )
        est = obs.update(frame, DT)
        if t > 0.5:
            terms.append(power_terms(est, params))
    return terms


def test_exact_electrics_close_the_electrical_balance() -> None:
    terms = sine_run(PARAMS)
    mean_ps = sum(abs(t.p_s) for t in terms) / len(terms)  # type: ignore[attr-defined]
    mean_err = sum(abs(t.electrical) for t in terms) / len(terms)  # type: ignore[attr-defined]
    assert mean_ps > 5.0
    assert mean_err < 0.005 * mean_ps
    wrong = sine_run(PARAMS.with_changes(r_m=PARAMS.r_m * 1.3))
    wrong_err = sum(abs(t.electrical) for t in wrong) / len(wrong)  # type: ignore[attr-defined]
    assert wrong_err > 10 * mean_err


def test_rates_follow_a_sine_with_small_lag() -> None:
    obs = HypoSeaObserver(PARAMS)
    w0 = 2 * math.pi * 1.0
    peaks = [0.0, 0.0]
    for k in range(round(2.0 / DT)):
        t = k * DT
        q_r = 2.0 * math.sin(w0 * t)
        est = obs.update(still(q_r, 0.0), DT)
        if t > 1.0:
            peaks[0] = max(peaks[0], est.dq_r)
            peaks[1] = max(peaks[1], est.ddq_r)
    assert peaks[0] == pytest.approx(2.0 * w0, rel=0.02)
    assert peaks[1] == pytest.approx(2.0 * w0 * w0, rel=0.03)


@pytest.mark.parametrize("method", ["consistent", "kalman"])
def test_value_rate_and_acceleration_are_of_one_instant(method: str) -> None:
    # Any linear filter turns a sine into a sine of the same frequency, and on one sampled
    # sine the second difference is exactly -(2 sin(w dt / 2) / dt)^2 times the value of the
    # same instant, and the central rate sin(w dt) / dt times its quadrature. An acceleration
    # one sample older than the value misses the first by w dt (0.6 % here).
    obs = HypoSeaObserver(PARAMS, ObserverTuning(method=method))
    w0 = 2 * math.pi * 2.0
    w_acc = (2 * math.sin(w0 * DT / 2) / DT) ** 2
    w_rate = math.sin(w0 * DT) / DT
    acc_misses = []
    radii = []  # (x, dx / w) on a circle
    for k in range(round(2.0 / DT)):
        est = obs.update(still(3.0 * math.sin(w0 * k * DT), 0.0), DT)
        if k * DT > 1.0:
            acc_misses.append(abs(est.ddq_r + w_acc * est.q_r))
            radii.append(math.hypot(est.q_r, est.dq_r / w_rate))
    amplitude = max(radii)
    assert amplitude > 2.0
    assert max(acc_misses) < 2e-4 * w_acc * amplitude
    assert min(radii) > (1 - 2e-4) * amplitude


def test_steady_gain_is_a_stable_filter() -> None:
    k0, k1, k2 = steady_gain(DT, 60.0)
    assert 0 < k0 < 1 and k1 > 0 and k2 > 0
    with pytest.raises(ObserverError, match="dt must be"):
        steady_gain(0.0, 60.0)


def test_bad_dt_and_tuning_are_refused() -> None:
    obs = HypoSeaObserver(PARAMS)
    obs.update(still(0.0, 0.0), DT)
    with pytest.raises(ObserverError, match="dt must be"):
        obs.update(still(0.0, 0.0), -1.0)
    with pytest.raises(ObserverError, match="method"):
        ObserverTuning(method="magic")
    with pytest.raises(ObserverError, match="bandwidth_hz"):
        ObserverTuning(bandwidth_hz=0.0)


def test_kalman_step_matches_its_matrix_form() -> None:
    # The per-frame step is written out in scalars for speed; it must stay the filter its
    # docstring states: predict with F, correct with the gain, then the output stage as an
    # explicit chain (ddx first, then dx, then x) toward the Kalman state.
    tuning = ObserverTuning()
    obs = HypoSeaObserver(PARAMS, tuning)
    k = np.array(_gain_near(DT, tuning.bandwidth_hz))  # the grid gain the observer uses
    w = 2 * math.pi * tuning.output_hz
    g = np.array([w**3, 3 * w**2, 3 * w])
    f = np.array([[1.0, DT, DT * DT / 2], [0.0, 1.0, DT], [0.0, 0.0, 1.0]])
    frames = [
        still(0.3 * math.sin(n * 0.02), 0.02 * math.cos(n * 0.03), 2.0 * math.sin(n * 0.05))
        for n in range(400)
    ]
    obs.update(frames[0], DT)
    # The channels whose measurement is a plain scaling: rotor angle, current, supply.
    picked = {0: lambda fr: fr.position / 1e5, 3: lambda fr: fr.real_current_ma * 1e-3}
    picked[4] = lambda fr: fr.v_supply_mv * 1e-3
    kalman = {ch: np.array([obs._channels[ch].x, 0.0, 0.0]) for ch in picked}
    out = {ch: np.array([obs._channels[ch].x, 0.0, 0.0]) for ch in picked}
    for frame in frames[1:]:
        obs.update(frame, DT)
        for ch, measure in picked.items():
            c = obs._channels[ch]
            pred = f @ kalman[ch]
            kalman[ch] = pred + k * (measure(frame) - pred[0])
            ddx = out[ch][2] + DT * float(g @ (kalman[ch] - out[ch]))
            dx = out[ch][1] + DT * ddx
            out[ch] = np.array([out[ch][0] + DT * dx, dx, ddx])
            scale = 1.0 + np.abs(out[ch])
            assert np.all(np.abs(np.array([c.x, c.dx, c.ddx]) - out[ch]) <= 1e-12 * scale)
            assert np.all(np.abs(np.array([c.kx, c.kdx, c.kddx]) - kalman[ch]) <= 1e-12 * scale)


def test_update_is_cheap() -> None:
    obs = HypoSeaObserver(PARAMS)
    frames = [still(math.sin(k * 0.01), 0.01 * math.cos(k * 0.01), 0.5) for k in range(2000)]
    start = time.perf_counter()
    for frame in frames:
        power_terms(obs.update(frame, DT), PARAMS)
    per_update_us = (time.perf_counter() - start) / len(frames) * 1e6
    assert per_update_us < 200.0  # about 15 us here; the budget is 100 us
