"""``jimi bench identify``: identification over many drawn truths, error and interval coverage.

Each draw makes new truths (every one within +-25 % of its default, as
``tests/test_identify_recording.py`` draws them), runs the bench emulator in this process
through the chirp of ``jimi record --excite chirp`` (position commands at 1 kHz, every frame
kept, the first ``ARMED_SKIP_S`` armed dropped as ``identify_recording`` drops it) and
identifies with ``identify_run`` from the belief the test starts from. Each draw seeds the
emulator's current-sensor noise with its own seed (``Emulator(noise_seed=...)``), so the
draws' coverage counts are over independent noise, not over one noise table shifted.

Each run also gives the rotor's rms speed (over the identified frames) and the peak sensed
current of its whole chirp.
Per parameter: the worst relative error, the widest relative half width, and how many draws'
95 % intervals held the truth. Headless and faster than real time: about 5 s of CPU per draw
(half emulation, half identification).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from backend.observer import ObserverParams
from backend.observer.identify import identify_run
from console.recording import ARMED_SKIP_S, COMMAND_HZ, EXCITE_WATCHDOG_MS, chirp_target
from drivers.messages import COUNTS_PER_RAD, Command, InputMode, Telemetry
from sim.bench import BenchPlant
from sim.emulator import Emulator, LocalHost
from sim.errors import SimError
from sim.params import TrueParams, parse_params

#: (section, key, default) of every drawn truth; each is drawn within +-25 % of its default.
DRAWN = (
    ("hyposea", "r_ohm", 1.2),
    ("hyposea", "l_h", 0.0014),
    ("hyposea", "k_t_nm_per_a", 0.3),
    ("hyposea", "b_rotor_nms", 2.0e-4),
    ("hyposea", "spring_k_n_per_m", 30_820.0),
    ("bench", "link_damping_nms", 0.01),
    ("bench", "tip_mass_kg", 2.0),
    ("bench", "rod_length_m", 0.3),
)
#: The issue's eight parameters, by their reported names.
CHECKED = ("r_m", "l_m", "k_t", "b_r", "k_e", "j_l", "b_l", "m_l*l_l")
#: The truth on which l_m once missed its interval (R dt / L = 0.55): always the first draw.
FIRST_SEED = 2919216535
#: Length of each draw's chirp [s], as the recording test's.
CHIRP_S = 20.0


def truth_toml(seed: int) -> str:
    """The ``--params`` file of draw ``seed``."""
    rng = np.random.default_rng(seed)
    sections: dict[str, list[str]] = {"hyposea": [], "bench": []}
    for section, key, default in DRAWN:
        sections[section].append(f"{key} = {default * rng.uniform(0.75, 1.25)!r}")
    return "".join(f"[{name}]\n" + "\n".join(lines) + "\n" for name, lines in sections.items())


def expected(truth: TrueParams) -> dict[str, float]:
    """The identified names' true values (the link inertia as MuJoCo has it)."""
    belief = ObserverParams.from_true(
        truth, link_inertia_kgm2=BenchPlant(truth).link_inertia_kgm2(0)
    )
    return {**belief.as_dict(), "m_l*l_l": belief.m_l * belief.l_l}


def start_belief(truth: TrueParams) -> ObserverParams:
    """The recording test's starting belief: the geometry known, the rest the panel's."""
    return ObserverParams(deflection_offset=0, r=truth.hyposea.spring_r_m, p=0.01)


def chirp_frames(truth: TrueParams, noise_seed: int) -> tuple[list[Telemetry], float]:
    """Every frame of a 20 s chirp on a headless bench emulator whose current-sensor noise is
    drawn from ``noise_seed`` (the first ``ARMED_SKIP_S`` included), and the sample time [s]."""
    emulator = Emulator(params=truth, noise_seed=noise_seed)
    host = LocalHost(emulator)
    firmware = emulator.firmwares[0]
    dt = emulator.plant.dt
    host.arm(0, replace(firmware.config, bcast_period=1, watchdog_ms=EXCITE_WATCHDOG_MS))
    centre = firmware.telemetry().position
    every = max(1, round(1.0 / (COMMAND_HZ * dt)))
    frames = []
    for k in range(round(CHIRP_S / dt)):
        if k % every == 0:
            target = chirp_target(centre, k * dt, CHIRP_S)
            host.send(0, Command(int(InputMode.POSITION), target, 0.0, 0))
        emulator.step()
        frames.append(firmware.telemetry())
    if firmware.faults or not firmware.armed:
        raise SimError(f"the chirp faulted the bench (faults 0x{firmware.faults:02x})")
    return frames, dt


def run_draw(seed: int) -> dict[str, Any]:
    """One draw: R dt / L, and per parameter the relative error, half width and coverage."""
    truth = parse_params(truth_toml(seed))
    t0 = time.process_time()
    every_frame, dt = chirp_frames(truth, noise_seed=seed)
    frames = every_frame[round(ARMED_SKIP_S / dt) :]  # as identify_recording drops them
    t1 = time.process_time()
    result = identify_run(frames, dt, start_belief(truth), skip_s=0.0)
    t2 = time.process_time()
    truths = expected(truth)
    parameters = {}
    for name in CHECKED:
        found = result[name]
        parameters[name] = {
            "error_pct": 100 * (found.value / truths[name] - 1),
            "half_width_pct": 100 * found.half_width_95 / truths[name],
            "covered": abs(found.value - truths[name]) <= found.half_width_95,
        }
    speed = np.array([f.quick_speed for f in frames], dtype=np.float64) / COUNTS_PER_RAD
    return {
        "seed": seed,
        "r_dt_over_l": truth.hyposea.r_ohm * dt / truth.hyposea.l_h,
        "rotor_speed_rms_rad_s": float(np.sqrt(np.mean(speed**2))),
        "peak_current_a": max(abs(f.real_current_ma) for f in every_frame) * 1e-3,
        "parameters": parameters,
        "cpu_emulate_s": t1 - t0,
        "cpu_identify_s": t2 - t1,
    }


def run_identify_bench(draws: int = 24) -> dict[str, Any]:
    """Identify on ``draws`` drawn truths (the first is FIRST_SEED) and summarise."""
    if not 1 <= draws <= 1000:
        raise SimError(f"draws must be in 1..1000, got {draws}")
    rng = np.random.default_rng(0)
    seeds = [FIRST_SEED, *(int(s) for s in rng.integers(2**32, size=draws - 1))]
    runs = [run_draw(seed) for seed in seeds]
    summary = {
        name: {
            "worst_error_pct": max((r["parameters"][name]["error_pct"] for r in runs), key=abs),
            "widest_half_width_pct": max(r["parameters"][name]["half_width_pct"] for r in runs),
            "covered": sum(bool(r["parameters"][name]["covered"]) for r in runs),
        }
        for name in CHECKED
    }
    return {
        "draws": len(runs),
        "parameters": summary,
        "all_covered": sum(all(p["covered"] for p in r["parameters"].values()) for r in runs),
        "cpu_per_draw_s": float(np.mean([r["cpu_emulate_s"] + r["cpu_identify_s"] for r in runs])),
        "runs": runs,
    }
