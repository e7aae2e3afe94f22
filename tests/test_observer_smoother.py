"""Fixed-lag smoothing: the seed's difference matrix, the kernel, and the bench's balances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.observer import ObserverError, balance_closure, power_terms
from backend.observer.smoother import (
    FixedLagSmoother,
    central_difference_matrix,
    derivative,
    smooth,
    smooth_run,
    smoothing_kernel,
)
from drivers.messages import Heartbeat, Telemetry
from sim.emulator import Emulator
from tests.test_observer_bench import SINE, Host, true_params

H = 0.0005


def test_difference_matrix_rows_are_the_seeds() -> None:
    d = central_difference_matrix(9, H) * H
    assert d[4, 2:7] == pytest.approx([1 / 12, -2 / 3, 0.0, 2 / 3, -1 / 12])
    t = np.arange(9) * H
    # Fourth order: exact on quartics in the interior, exact on parabolas at the ends.
    assert (central_difference_matrix(9, H) @ t**4)[2:-2] == pytest.approx(4 * t[2:-2] ** 3)
    assert central_difference_matrix(9, H) @ t**2 == pytest.approx(2 * t)
    assert derivative(t**4, H)[2:-2] == pytest.approx(4 * t[2:-2] ** 3)
    with pytest.raises(ObserverError, match="at least 5"):
        central_difference_matrix(4, H)


def test_kernel_is_zero_phase_and_keeps_parabolas() -> None:
    kernel = smoothing_kernel(60, 20.0, H)
    assert len(kernel) == 121
    assert kernel == pytest.approx(kernel[::-1])
    assert kernel.sum() == pytest.approx(1.0)
    t = np.arange(600) * H
    y = 3.0 + 2.0 * t - 5.0 * t**2
    out = smooth(y, kernel, H)
    inner = slice(70, -70)
    assert out.x[inner] == pytest.approx(y[inner])
    assert out.dx[inner] == pytest.approx((2.0 - 10.0 * t)[inner], abs=1e-6)
    assert out.ddx[inner] == pytest.approx(np.full(600, -10.0)[inner])
    with pytest.raises(ObserverError, match="lag must be"):
        smoothing_kernel(1, 20.0, H)
    with pytest.raises(ObserverError, match="samples to smooth"):
        smooth(y[:50], kernel, H)


def test_smoothing_a_sine_has_no_lag() -> None:
    t = np.arange(4000) * H
    y = np.round(2.0 * np.sin(2 * math.pi * t) * 1e5) / 1e5  # quantised like an encoder
    out = smooth(y, smoothing_kernel(150, 10.0, H), H)
    inner = slice(200, -200)
    speed = 2.0 * 2 * math.pi * np.cos(2 * math.pi * t)
    assert np.max(np.abs(out.dx - speed)[inner]) < 0.01 * 4 * math.pi


def test_bench_balances_close_on_smoothed_estimates() -> None:
    emulator = Emulator()
    host = Host(emulator)
    host.arm(SINE)
    truth = true_params(emulator)
    frames: list[Telemetry] = []
    for k in range(round(3.0 / emulator.plant.dt)):
        if k % 100 == 0:
            host.send(Heartbeat(hold=True))
        emulator.step()
        frames.append(emulator.firmwares[0].telemetry())
    estimates = smooth_run(frames, emulator.plant.dt, truth)
    result = balance_closure([power_terms(e, truth) for e in estimates if e.time_s > 1.0])
    assert result.mean_p_s > 1.0
    assert result.electrical < 0.002  # 0.4 % with the emulator's current a step off its angles
    assert result.rotor < 0.01
    # t_ext is averaged over the kept estimates only: averaged over the smoother's edge too,
    # the run's last 0.2 s left 1.4 % here; now 0.24 %.
    assert result.link < 0.005
    assert result.total < 0.01
    with pytest.raises(ObserverError, match="no frames"):
        smooth_run([], emulator.plant.dt, truth)
    with pytest.raises(ObserverError, match="ext_time_constant_s must be > 0"):
        smooth_run(frames, emulator.plant.dt, truth, ext_time_constant_s=-0.1)


def test_fixed_lag_stream_matches_the_batch_smoother() -> None:
    emulator = Emulator()
    host = Host(emulator)
    host.arm(SINE)
    truth = true_params(emulator)
    dt = emulator.plant.dt
    stream = FixedLagSmoother(truth, dt, lag=40, bandwidth_hz=15.0)
    assert stream.delay_s == pytest.approx(44 * dt)
    frames: list[Telemetry] = []
    streamed = []
    for k in range(600):
        if k % 100 == 0:
            host.send(Heartbeat(hold=True))
        emulator.step()
        frames.append(emulator.firmwares[0].telemetry())
        est = stream.update(frames[-1])
        if est is not None:
            streamed.append(est)
    batch = smooth_run(frames, dt, truth, lag=40, bandwidth_hz=15.0)
    assert len(streamed) == 600 - (2 * 40 + 9) + 1
    by_time = {round(e.time_s / dt): e for e in streamed}
    for b in batch:
        s = by_time[round(b.time_s / dt)]
        for name in ("q_r", "dq_r", "ddq_r", "q_l", "ddq_l", "q_e", "dq_e", "i_m", "di_m", "v_a"):
            assert getattr(s, name) == pytest.approx(getattr(b, name), rel=1e-7, abs=1e-7), name
