"""The MuJoCo bench plant and the headless emulator: forces, energy, stops, supply, scenarios."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from backend.hyposea import (
    HypoSeaParams,
    deflection,
    motor_current_step,
    spring_energy,
    spring_torque,
)
from console.power_run import SINE as POWER_SINE
from drivers.messages import Command, ConfigWrite, Heartbeat, InputMode, MsgType, Packet, Request
from drivers.protocol import encode
from sim.actuator import DEFLECTION_STOP_NM_PER_RAD, HypoSeaDrive
from sim.bench import BenchPlant, bench_xml
from sim.emulator import Emulator, LocalHost
from sim.errors import ScenarioError, SimError
from sim.params import BenchParams, TrueParams
from sim.scenarios import SCENARIOS, get_scenario

HOST = ("10.0.0.1", 5000)


def test_applied_forces_are_the_shared_formulas() -> None:
    plant = BenchPlant(TrueParams())
    p = plant.params.hyposea
    plant.place(0, q_r_rad=17 * 0.5, q_l_rad=0.2)
    plant.drive(0, 6.0)
    plant.step()
    # The next step's forces come from the state the sensors see before it.
    before = plant.sense(0)
    assert before.current_a > 0
    plant.step()
    q_e = deflection(before.q_r_rad, before.q_l_rad, p.gear_ratio)
    tau_e = spring_torque(q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)
    rotor, link = plant.data.qfrc_applied.tolist()
    assert link == pytest.approx(tau_e)
    assert rotor == pytest.approx(p.k_t_nm_per_a * before.current_a - tau_e / p.gear_ratio)
    # Opening the bridge stops the current, and the motor torque, at once.
    plant.drive(0, None)
    assert plant.actuator(0).current_a == 0.0


def test_each_sample_obeys_the_formulas_at_one_instant() -> None:
    # The emulator's own true states, sampled as a board samples them (before each step),
    # during the sine bounce of `jimi power`: MuJoCo's semi-implicit Euler step with implicit
    # joint damping is, per sample k and with v_(k+1) = (q_(k+1) - q_k) / dt,
    #   link   J_l (v_(k+1) - v_k) / dt + b_l v_(k+1) + m_l g l_l sin q_k = tau_e(q_k)
    #   rotor  J_r (v_(k+1) - v_k) / dt + b_r v_(k+1) + tau_e(q_k) / N    = K_T i_k
    #   motor  i_(k+1) = motor_current_step(i_k, v_k applied, v_(k+1), dt)
    # with i_k the current of the same sample as q_k: the pairing the observer assumes.
    emulator = Emulator()
    host = LocalHost(emulator)
    host.arm(0, POWER_SINE)
    plant = emulator.plant
    assert isinstance(plant, BenchPlant)
    p, bench = emulator.params.hyposea, emulator.params.bench
    j_l = plant.link_inertia_kgm2(0)
    mgl = 9.81 * (
        bench.rod_mass_kg * bench.rod_length_m / 2 + bench.tip_mass_kg * bench.rod_length_m
    )
    states, volts = [], []
    for k in range(2000):  # 1 s
        if k % 100 == 0:
            host.send(0, Heartbeat(hold=True))
        states.append(plant.sense(0))
        emulator.step()
        volts.append(plant.actuator(0).voltage_v)
    states.append(plant.sense(0))
    dt = plant.dt
    link_miss = rotor_miss = current_miss = link_torque = rotor_torque = 0.0
    for k in range(200, 1999):
        s, s1 = states[k], states[k + 1]
        assert s1.q_l_rad - s.q_l_rad == pytest.approx(dt * s1.w_l_rad_s, abs=1e-15)
        tau_e = spring_torque(
            deflection(s.q_r_rad, s.q_l_rad, p.gear_ratio),
            p.spring_k_n_per_m,
            p.spring_r_m,
            p.pretension_m,
        )
        link = j_l * (s1.w_l_rad_s - s.w_l_rad_s) / dt + bench.link_damping_nms * s1.w_l_rad_s
        link_miss = max(link_miss, abs(link + mgl * math.sin(s.q_l_rad) - tau_e))
        rotor = p.j_rotor_kgm2 * (s1.w_r_rad_s - s.w_r_rad_s) / dt + p.b_rotor_nms * s1.w_r_rad_s
        motor = p.k_t_nm_per_a * s.current_a
        rotor_miss = max(rotor_miss, abs(rotor + tau_e / p.gear_ratio - motor))
        volt = volts[k]
        assert volt is not None
        stepped = motor_current_step(s.current_a, volt, s1.w_r_rad_s, dt, p)
        current_miss = max(current_miss, abs(stepped - s1.current_a))
        link_torque = max(link_torque, abs(tau_e))
        rotor_torque = max(rotor_torque, abs(motor))
    assert link_torque > 3.0 and rotor_torque > 0.2  # the bench works
    assert link_miss < 1e-9 * link_torque
    # The rotor body (MuJoCo needs a mass) adds 1e-10 kg m^2 to the armature.
    assert rotor_miss < 1e-6 * rotor_torque
    assert current_miss < 1e-12


def test_a_voltage_step_moves_the_rotor_as_a_fifty_times_finer_run() -> None:
    # The sampled current acts over the step, so the voltage a board applies at a sample
    # moves the rotor only through the current it builds, as in continuous time. (Applying
    # the end-of-step current instead had the rotor a whole step ahead: 7 mrad off here.)
    def rotor_angles(physics_hz: float) -> tuple[list[float], list[float]]:
        plant = BenchPlant(TrueParams(), physics_hz=physics_hz)
        plant.place(0, 0.0, 0.0)
        times, angles = [0.0], [0.0]
        for _ in range(round(0.01 * physics_hz)):
            plant.drive(0, 3.0)
            plant.step()
            times.append(plant.time_s)
            angles.append(plant.sense(0).q_r_rad)
        return times, angles

    times, coarse = rotor_angles(2000.0)
    fine_times, fine = rotor_angles(100_000.0)
    reference = np.interp(times, fine_times, fine)
    assert max(fine) > 0.05  # the rotor turns
    assert max(abs(a - b) for a, b in zip(coarse, reference, strict=True)) < 2e-3


def test_the_spring_end_stop_engages_beyond_max_deflection() -> None:
    drive = HypoSeaDrive(HypoSeaParams())
    p = drive.params
    q_e = p.max_deflection_rad + 0.01
    plain = spring_torque(q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)
    assert drive.spring_torque_nm(17 * q_e, 0.0, 0.0, 0.0) == pytest.approx(
        plain + DEFLECTION_STOP_NM_PER_RAD * 0.01
    )
    assert drive.spring_torque_nm(-17 * q_e, 0.0, 0.0, 0.0) == pytest.approx(-plain - 20.0)


def test_a_free_swing_keeps_its_energy() -> None:
    # No friction anywhere and the bridge open: pendulum, spring and rotor trade energy.
    lossless = TrueParams(
        hyposea=HypoSeaParams(b_rotor_nms=0.0), bench=BenchParams(link_damping_nms=0.0)
    )
    plant = BenchPlant(lossless)
    m, d = plant.model, plant.data
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    p = lossless.hyposea
    plant.place(0, q_r_rad=17 * 1.0, q_l_rad=1.0)

    def energy() -> float:
        q_r, q_l = d.qpos.tolist()
        q_e = deflection(q_r, q_l, p.gear_ratio)
        mujoco.mj_energyPos(m, d)
        mujoco.mj_energyVel(m, d)
        return float(sum(d.energy)) + spring_energy(
            q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m
        )

    start = energy()
    lowest = highest = start
    for _ in range(4000):  # 2 s, more than one swing
        plant.drive(0, None)
        plant.step()
        e = energy()
        lowest, highest = min(lowest, e), max(highest, e)
    swing = 2.2 * 9.81 * 0.3  # the scale of the energies exchanged
    assert (highest - lowest) / swing < 0.02
    assert plant.warnings() == 0


def test_the_link_rests_on_its_hard_stop() -> None:
    plant = BenchPlant(TrueParams())
    plant.place(0, q_r_rad=17 * 2.5, q_l_rad=2.5)
    for _ in range(2000):
        plant.drive(0, 3.0)  # the motor winds the spring, which pushes the link outwards
        plant.step()
    state = plant.sense(0)
    assert 2.58 < state.q_l_rad < 2.62
    assert state.current_a > 0.5  # still winding the spring against the stop


def test_benches_in_one_model_are_independent() -> None:
    plant = BenchPlant(TrueParams(), count=3)
    assert plant.actuator_count == 3
    for _ in range(200):
        for k in range(3):
            plant.drive(k, 5.0 if k == 1 else None)
        plant.step()
    still, moved, other = (plant.sense(k) for k in range(3))
    assert moved.q_r_rad > 1.0
    assert still == other
    assert still.q_r_rad == still.q_l_rad == 0.0


def test_braking_at_half_duty_regenerates_into_the_supply() -> None:
    emulator = Emulator()
    seq = iter(range(1, 100))

    def send(message: object) -> None:
        emulator.receive(0, encode(Packet(0, next(seq), 0, message)), HOST)  # type: ignore[arg-type]

    send(Request(MsgType.MOVE, 1))
    send(Command(InputMode.PWM, 0, 0.0, 10_000))
    emulator.run_for(0.05)
    motoring = emulator.plant.sense(0).v_bus_v
    send(Command(InputMode.PWM, 0, 0.0, 5000))
    peak = 0.0
    for _ in range(100):
        emulator.step()
        peak = max(peak, emulator.plant.sense(0).v_bus_v)
    nominal = HypoSeaParams().supply_v
    assert motoring < nominal < peak


def test_headless_runs_follow_simulated_time() -> None:
    emulator = Emulator(physics_hz=1000.0)
    start = emulator.clock.monotonic_ns()
    emulator.run_for(0.25)
    assert emulator.steps == 250
    assert emulator.clock.monotonic_ns() - start == 250_000_000
    assert emulator.plant.time_s == pytest.approx(0.25)


def test_a_config_write_reaches_the_board_headless() -> None:
    emulator = Emulator(count=2)
    board = emulator.firmware("Bench2")
    config = board.config
    emulator.receive(1, encode(Packet(0, 1, 0, ConfigWrite(5, config))), HOST)
    (reply,) = emulator.outbox("Bench2")
    assert reply[1] == HOST
    assert emulator.outbox("Bench1") == []
    with pytest.raises(ScenarioError, match="Bench1"):
        emulator.firmware("Hip")


def test_generated_xml_names_and_timestep() -> None:
    xml = bench_xml(TrueParams(), 2, 4000.0)
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.opt.timestep == pytest.approx(1 / 4000)
    names = {model.joint(j).name for j in range(model.njnt)}
    assert names == {"rotor1", "link1", "rotor2", "link2"}
    assert model.jnt_range[model.joint("link1").id].tolist() == pytest.approx([-2.6, 2.6])
    assert model.dof_armature[model.joint("rotor1").dofadr[0]] == pytest.approx(2.5e-5)


@pytest.mark.parametrize(("count", "hz"), [(0, 2000.0), (1, 10.0), (1, math.inf)])
def test_bad_bench_shapes_are_refused(count: int, hz: float) -> None:
    with pytest.raises(ScenarioError):
        bench_xml(TrueParams(), count, hz)


def test_scenario_registry() -> None:
    assert "bench" in SCENARIOS
    assert get_scenario("bench").board_names(1) == ("Bench",)
    assert get_scenario("bench").board_names(3) == ("Bench1", "Bench2", "Bench3")
    with pytest.raises(ScenarioError, match="known"):
        get_scenario("moonbase")


def _sensed_currents(emulator: Emulator, board: int = 0, steps: int = 200) -> list[int]:
    """The raw current board ``board`` reads with its bridge open: the sensor's noise alone."""
    out = []
    for _ in range(steps):
        emulator.step()
        out.append(emulator.firmwares[board].telemetry().real_current_ma)
    return out


def test_a_noise_seed_draws_new_sensor_noise_and_the_default_stays() -> None:
    default = _sensed_currents(Emulator())
    assert any(default)  # the idle board reads its sensor's noise
    assert _sensed_currents(Emulator(noise_seed=None)) == default
    # Board 0 is seeded 0 by default, whatever else runs beside it.
    assert _sensed_currents(Emulator(count=2)) == default
    seeded = _sensed_currents(Emulator(noise_seed=7))
    assert _sensed_currents(Emulator(noise_seed=7)) == seeded  # reproducible
    assert seeded != default
    assert _sensed_currents(Emulator(noise_seed=8)) != seeded
    two = Emulator(count=2, noise_seed=7)
    assert _sensed_currents(two, 0) == seeded
    assert _sensed_currents(Emulator(count=2, noise_seed=7), 1) != seeded
    with pytest.raises(SimError, match="noise_seed"):
        Emulator(noise_seed=-1)
