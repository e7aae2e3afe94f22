"""Identification from the power balances on a 20 s bench run with non-default truths."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.hyposea import HypoSeaParams
from backend.observer import Estimate, HypoSeaObserver, ObserverError, ObserverParams
from backend.observer.identify import identify, identify_run, weighted_least_squares
from drivers.messages import ConfigWrite, Heartbeat, Telemetry
from sim.emulator import Emulator
from sim.params import TrueParams
from tests.test_observer_bench import SINE, Host, true_params

#: (start [s], amplitude [counts], period [ms]): several frequencies excite inertia and friction.
PLAN = ((5.0, 200_000, 1_000), (10.0, 250_000, 600), (15.0, 350_000, 900))


@pytest.fixture(scope="module")
def run() -> tuple[list[Estimate], ObserverParams, ObserverParams, list[Telemetry], float]:
    """20 s of SINE_BOUNCE on a plant that is not the default one; the belief is the default."""
    hyposea = HypoSeaParams(
        r_ohm=1.5, k_t_nm_per_a=0.27, b_rotor_nms=3e-4, j_rotor_kgm2=3e-5, l_h=0.0018
    )
    truth = TrueParams(hyposea=hyposea)
    truth = replace(truth, bench=replace(truth.bench, link_damping_nms=0.03))
    emulator = Emulator(params=truth)
    host = Host(emulator)
    host.arm(SINE)
    belief = ObserverParams.from_true(TrueParams())
    observer = HypoSeaObserver(belief)
    dt = emulator.plant.dt
    firmware = emulator.firmwares[0]
    starts = {round(t / dt): (a, p) for t, a, p in PLAN}
    estimates = []
    frames: list[Telemetry] = []
    for k in range(round(20.0 / dt)):
        if k in starts:
            amplitude, period = starts[k]
            host.send(
                ConfigWrite(9, replace(SINE, sine_amplitude=amplitude, sine_period_ms=period))
            )
        if k % 100 == 0:
            host.send(Heartbeat(hold=True))
        emulator.step()
        frames.append(firmware.telemetry())
        est = observer.update(frames[-1], dt)
        if est.time_s > 0.5:
            estimates.append(est)
    assert firmware.faults == 0
    return estimates, belief, true_params(emulator), frames, dt


Run = tuple[list[Estimate], ObserverParams, ObserverParams, list[Telemetry], float]


def test_identification_on_smoothed_data_recovers_the_truth(run: Run) -> None:
    _, belief, truth, frames, dt = run
    result = identify_run(frames, dt, belief)
    assert result.iterations == 2  # the kinematic smoother does not depend on the belief
    for name in ("r_m", "l_m", "k_t", "j_r", "b_r", "j_l", "b_l"):
        assert result[name].value == pytest.approx(getattr(truth, name), rel=0.05), name
    assert result["m_l*l_l"].value == pytest.approx(truth.m_l * truth.l_l, rel=0.05)
    assert result.params.r_m == result["r_m"].value
    assert result.params.l_l == pytest.approx(result["m_l*l_l"].value / belief.m_l)


def test_identification_on_real_time_estimates(run: Run) -> None:
    estimates, belief, truth, _, _ = run
    result = identify(estimates, belief)
    # The electrical regression pairs each estimate with its neighbours: the ends have none.
    assert result.samples == len(estimates) - 2
    # The small terms too, now that the real-time estimates pair value, rate and acceleration
    # at one instant and the emulator pairs current and angles so (l_m -0.1 %, b_r -1.4 %,
    # b_l 0.0 % here, docs/power-balance.md; they were -12, -15 and -38 %).
    for name in ("r_m", "l_m", "k_t", "j_r", "b_r", "j_l", "b_l"):
        assert result[name].value == pytest.approx(getattr(truth, name), rel=0.05), name
        assert result.params.as_dict()[name] == result[name].value
    assert result["m_l*l_l"].value == pytest.approx(truth.m_l * truth.l_l, rel=0.05)
    low, high = result["r_m"].interval
    assert low < result["r_m"].value < high


def test_least_squares_on_exact_data_and_degenerate_runs() -> None:
    rng = np.random.default_rng(1)
    u = rng.normal(size=(200, 3))
    phi, half = weighted_least_squares(u, u @ np.array([1.0, -2.0, 0.5]))
    assert phi == pytest.approx([1.0, -2.0, 0.5])
    assert np.all(half < 1e-9)
    with pytest.raises(ObserverError, match="singular"):
        weighted_least_squares(np.zeros((50, 2)), np.ones(50))
    with pytest.raises(ObserverError, match="more than 3 samples"):
        weighted_least_squares(u[:3], np.ones(3))
    with pytest.raises(ObserverError, match="run of estimates"):
        identify([], ObserverParams())


def test_a_cut_run_is_not_differenced_across_the_cut(run: Run) -> None:
    """Estimates with a stretch missing (a time jump): the electrical regression pairs only
    neighbours one sample apart, so each side loses just its two end samples."""
    estimates, belief, truth, _, _ = run
    half = len(estimates) // 2
    cut = estimates[:half] + estimates[half + 1000 :]
    result = identify(cut, belief)
    assert result.samples == len(cut) - 4
    assert result["l_m"].value == pytest.approx(truth.l_m, rel=0.05)
    with pytest.raises(ObserverError, match="dt must be a finite time"):
        identify(cut, belief, dt=0.0)
    # Every other estimate: none has a neighbour one sample apart.
    dt = estimates[1].time_s - estimates[0].time_s
    with pytest.raises(ObserverError, match="needs at least 10: give a run of consecutive"):
        identify(estimates[:400:2], belief, dt=dt)
