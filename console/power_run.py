"""``jimi power``: how well the power balance closes on an emulator run.

The bench emulator runs headless (every board datagram encoded and decoded as over UDP, as
fast as the CPU allows); the observer's parameters are the emulator's true ones, so every
error left is the estimator's own. The first second is dropped (the filters settle).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from backend.observer import HypoSeaObserver, ObserverParams, balance_closure, power_terms
from console.errors import ConsoleError
from drivers.messages import BoardConfig, Heartbeat, InputMode
from sim.emulator import Emulator, LocalHost
from sim.params import load_params

INPUTS = ("sine", "hold")
SETTLE_S = 1.0
#: 3 rad of rotor at 1.25 Hz: enough power through every group to measure its error.
SINE = BoardConfig(
    input_mode=InputMode.SINE_BOUNCE,
    bcast_period=1,
    watchdog_ms=1_000,
    sine_amplitude=300_000,
    sine_period_ms=800,
)


class PowerRunError(ConsoleError):
    """A power-closure run was asked for something it cannot do."""

    def __init__(self, message: str) -> None:
        super().__init__("POWER_RUN", message)


def power_closure(
    scenario: str = "bench",
    input_mode: str = "sine",
    seconds: float = 5.0,
    params_file: Path | None = None,
    observer_overrides: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Run and report ``total_error_ratio`` and ``group_error_ratio`` (JSON-ready).

    ``observer_overrides`` changes the belief away from the truth (e.g. ``{"r_m": 3.4}``) to
    see which balance a wrong parameter opens.
    """
    if scenario != "bench":
        raise PowerRunError(f"--scenario {scenario!r}: the power balance runs on 'bench' only")
    if input_mode not in INPUTS:
        raise PowerRunError(f"--input must be one of {INPUTS}, got {input_mode!r}")
    if not SETTLE_S < seconds <= 600:
        raise PowerRunError(f"--seconds must be in ({SETTLE_S}, 600], got {seconds}")
    emulator = Emulator(scenario, params=load_params(params_file))
    host = LocalHost(emulator)
    config = SINE if input_mode == "sine" else replace(SINE, input_mode=InputMode.POSITION)
    host.arm(0, config)
    firmware = emulator.firmwares[0]
    truth = ObserverParams.from_true(
        emulator.params,
        deflection_offset=firmware.constants.deflection_offset,
        link_inertia_kgm2=emulator.plant.link_inertia_kgm2(0),  # type: ignore[attr-defined]
    )
    belief = truth.with_changes(**observer_overrides) if observer_overrides else truth
    observer = HypoSeaObserver(belief)
    dt = emulator.plant.dt
    terms = []
    settle = round(SETTLE_S / dt)  # on the step count: a float sum of dt can fall short of it
    for k in range(round(seconds / dt)):
        if k % 100 == 0:
            host.send(0, Heartbeat(hold=True))
        emulator.step()
        estimate = observer.update(firmware.telemetry(), dt)
        if k >= settle:
            terms.append(power_terms(estimate, belief))
    if firmware.faults:
        raise PowerRunError(f"the bench faulted during the run (faults 0x{firmware.faults:02x})")
    if not terms:
        raise PowerRunError(f"--seconds {seconds} leaves no samples after the {SETTLE_S} s settle")
    closure = balance_closure(terms)
    return {
        "scenario": scenario,
        "input": input_mode,
        "seconds": seconds,
        "samples": len(terms),
        "mean_p_s_w": _json_ratio(closure.mean_p_s),
        "total_error_ratio": _json_ratio(closure.total),
        "group_error_ratio": {
            "electrical": _json_ratio(closure.electrical),
            "rotor": _json_ratio(closure.rotor),
            "spring": _json_ratio(closure.spring),
            "link": _json_ratio(closure.link),
        },
        "observer": belief.as_dict(),
    }


def _json_ratio(ratio: float) -> float | None:
    """A closure figure for JSON: null where it is undefined (NaN and inf are not JSON)."""
    return ratio if math.isfinite(ratio) else None
