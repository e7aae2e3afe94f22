"""The observer on the emulated bench: SINE_BOUNCE, observer = truth, the balances close.

The emulator runs headless (no sockets): datagrams go in through ``Emulator.receive``, and
telemetry is either decoded from the outbox or taken from ``Firmware.telemetry()``.
"""

from __future__ import annotations

import pytest

from backend.observer import (
    Closure,
    HypoSeaObserver,
    ObserverParams,
    PowerTerms,
    balance_closure,
    power_terms,
)
from drivers.messages import (
    BoardConfig,
    Heartbeat,
    InputMode,
    Message,
    Telemetry,
)
from drivers.protocol import decode
from sim.emulator import Emulator, LocalHost

HOST = ("127.0.0.1", 40_000)
#: A livelier bounce than the default (2 rad rotor at 1 Hz): 3 rad at 1.25 Hz, 1.6 W mean.
SINE = BoardConfig(
    input_mode=InputMode.SINE_BOUNCE,
    bcast_period=1,  # 2 kHz telemetry, one frame per physics step
    watchdog_ms=1_000,
    sine_amplitude=300_000,
    sine_period_ms=800,
)


class Host:
    """Talks to board 0 of an emulator (the observer tests use one bench)."""

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        self._host = LocalHost(emulator)

    def send(self, message: Message) -> None:
        self._host.send(0, message)

    def arm(self, config: BoardConfig) -> None:
        self._host.arm(0, config)


def true_params(emulator: Emulator) -> ObserverParams:
    """The emulator's truth, with the link inertia read from the MuJoCo model itself."""
    return ObserverParams.from_true(
        emulator.params,
        deflection_offset=emulator.firmwares[0].constants.deflection_offset,
        link_inertia_kgm2=emulator.plant.link_inertia_kgm2(0),  # type: ignore[attr-defined]
    )


@pytest.fixture(scope="module")
def bench_run() -> tuple[Closure, Closure]:
    """3 s of SINE_BOUNCE; the balances of the last 2 s for the truth and for R_m + 30 %."""
    emulator = Emulator()
    host = Host(emulator)
    host.arm(SINE)
    truth = true_params(emulator)
    wrong = truth.with_changes(r_m=truth.r_m * 1.3)
    observers = [HypoSeaObserver(truth), HypoSeaObserver(wrong)]
    terms: list[list[PowerTerms]] = [[], []]
    firmware = emulator.firmwares[0]
    dt = emulator.plant.dt
    for k in range(round(3.0 / dt)):
        if k % 100 == 0:
            host.send(Heartbeat(hold=True))
        emulator.step()
        frame = firmware.telemetry()
        for observer, out in zip(observers, terms, strict=True):
            est = observer.update(frame, dt)
            if est.time_s > 1.0:
                out.append(power_terms(est, observer.params))
    assert firmware.faults == 0 and firmware.armed
    return balance_closure(terms[0]), balance_closure(terms[1])


def test_balances_close_with_the_truth(bench_run: tuple[Closure, Closure]) -> None:
    good, _ = bench_run
    assert good.mean_p_s > 1.0  # a real excitation, not a still bench
    # Issue 4's bound is 2 % on each; with margin, under 1 %.
    assert good.total < 0.01
    assert good.rotor < 0.01  # 0.7 %: the current sensor's 10 mA noise (0.02 % without)
    assert good.spring < 1e-9  # the link follows from rotor and deflection
    # A sample's current and angles pair at one instant in the emulator (sim.sea_plant):
    # paired a step apart, the Electrical error was 0.4 %; now 0.07 %.
    assert good.electrical < 0.002
    # The observer's value, rate and acceleration belong to one instant: with the
    # acceleration a sample older, the Link error was 0.95 %; now 0.09 %.
    assert good.link < 0.002


def test_wrong_resistance_shows_in_the_electrical_balance(
    bench_run: tuple[Closure, Closure],
) -> None:
    good, wrong = bench_run
    assert wrong.electrical > 5 * good.electrical
    assert wrong.electrical > 0.02
    assert wrong.rotor == pytest.approx(good.rotor)  # the mechanics do not see R_m


def test_decoded_broadcast_frames_give_the_same_estimates() -> None:
    emulator = Emulator()
    host = Host(emulator)
    host.arm(SINE)
    emulator.outbox("Bench")
    direct = HypoSeaObserver(true_params(emulator))
    decoded = HypoSeaObserver(direct.params)
    dt = emulator.plant.dt
    frames = 0
    for _ in range(400):
        emulator.step()
        a = direct.update(emulator.firmwares[0].telemetry(), dt)
        for data, addr in emulator.outbox("Bench"):
            assert addr == HOST
            message = decode(data, from_board=True).message
            if isinstance(message, Telemetry):
                b = decoded.update(message, dt)
                frames += 1
                assert b == a
    assert frames == 400
