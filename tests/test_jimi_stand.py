"""The test stand: an adjustable clamp height, the foot on the force plate, the PID holding."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import mujoco
import pytest

from backend.robot.description import jimi_description
from backend.robot.scenario import FORCE_PLATE_TOP_M, stand_height_range_m
from console.cli import main as jimi
from drivers.messages import ConfigWrite
from sim.emulator import Emulator
from sim.errors import ScenarioError
from sim.headless import arm_boards, run_sim
from sim.jimi_sea_plant import STAND_PRELOAD_N, JimiSeaPlant
from sim.scenarios import ScenarioOptions
from sim.server import EmulatorServer


def _stand(height_m: float | None = None) -> tuple[Emulator, JimiSeaPlant]:
    emulator = Emulator("stand", options=ScenarioOptions(stand_height_m=height_m))
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    return emulator, plant


def _sole(plant: JimiSeaPlant) -> tuple[float, float]:
    """(x, z) of the lowest point of the foot sphere [m]."""
    m, d = plant.model, plant.data
    foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot")
    return float(d.geom_xpos[foot][0]), float(d.geom_xpos[foot][2] - m.geom_size[foot][0])


def test_two_clamp_heights_give_two_hip_heights_and_leg_postures() -> None:
    postures = {}
    for height in (0.45, 0.65):
        emulator, plant = _stand(height)
        assert plant.body_pose().z_m == pytest.approx(height, abs=1e-12)
        # The knee bends so that the sole sits on the plate, the foot under the hip.
        assert _sole(plant) == pytest.approx((0.0, FORCE_PLATE_TOP_M), abs=1e-9)
        postures[height] = plant.joint_angles()
        arm_boards(emulator, "hold")
        emulator.run_for(0.5)
        # Standing there: the plate carries the preload, the posture is kept.
        assert plant.ground_reaction_n() == pytest.approx(STAND_PRELOAD_N, rel=0.05)
        assert plant.joint_angles() == pytest.approx(postures[height], abs=3e-3)
    low_knee, low_hip = postures[0.45]
    high_knee, high_hip = postures[0.65]
    assert low_knee > 1.6 > 1.2 > high_knee  # the lower clamp bends the knee more
    assert abs(low_hip - high_hip) > 0.2


def test_an_unreachable_clamp_height_is_refused_with_the_reach() -> None:
    low, high = stand_height_range_m(jimi_description())
    assert 0.36 < low < 0.37 and 0.70 < high < 0.71  # knee 2.2 .. 0.2 rad
    _stand(low)
    _stand(high)  # both ends stand
    for bad in (high + 0.01, 0.9, low - 0.01, 0.1, math.nan, -0.5):
        with pytest.raises(ScenarioError, match="out of the leg's reach") as err:
            _stand(bad)
        assert f"from {low:.3f} to {high:.3f} m" in str(err.value)
    with pytest.raises(ScenarioError, match="scenario 'jimi' takes no stand_height_m"):
        Emulator("jimi", options=ScenarioOptions(stand_height_m=0.5))


def test_the_stand_height_reaches_emulate_sim_and_refuses_through_the_cli(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with EmulatorServer("stand", port=0, flash_dir=tmp_path, stand_height_m=0.6) as server:
        plant = server.emulator.plant
        assert isinstance(plant, JimiSeaPlant) and plant.body_pose().z_m == 0.6
    with pytest.raises(ScenarioError, match="reach"):
        EmulatorServer("stand", port=0, flash_dir=tmp_path, stand_height_m=0.8)
    args = ["sim", "--scenario", "stand", "--seconds", "0.2", "--json", "--stand-height"]
    assert jimi([*args, "0.6"]) == 0
    assert '"body_z_m": 0.6,' in capsys.readouterr().out
    assert jimi([*args, "0.8"]) == 2
    assert "out of the leg's reach" in capsys.readouterr().err
    assert jimi(["sim", "--scenario", "boom", "--seconds", "0.2", "--stand-height", "0.6"]) == 2
    assert "takes no stand_height_m" in capsys.readouterr().err


def test_the_report_gives_the_force_plates_reading_of_the_preload() -> None:
    report = run_sim("stand", 1.0)
    grf = report["grf"]
    assert grf["source"] == "force_plate"
    assert grf["final_n"] == pytest.approx(STAND_PRELOAD_N, rel=0.05)
    assert 0.8 * STAND_PRELOAD_N < grf["mean_n"] <= grf["peak_n"] < 1.2 * STAND_PRELOAD_N
    # The plate measures what the contact puts on the foot (the foot's own sensor agrees).
    emulator, plant = _stand()
    arm_boards(emulator)
    emulator.run_for(0.5)
    assert plant.ground_reaction_n() == pytest.approx(plant.foot_normal_force(), rel=1e-9)
    assert plant.ground_reaction_n() == pytest.approx(plant.foot_contact_force_world()[2])


def test_the_position_pid_holds_the_posture_and_carries_the_spring_torque() -> None:
    emulator, plant = _stand()
    home = plant.joint_angles()
    holding = plant.holding_torques()
    arm_boards(emulator, "hold")
    worst = 0.0
    plate = []
    for _ in range(40):  # 2 s in 50 ms chunks
        emulator.run_for(0.05)
        knee, hip = plant.joint_angles()
        worst = max(worst, abs(knee - home[0]), abs(hip - home[1]))
        plate.append(plant.ground_reaction_n())
        for name in emulator.names:
            emulator.outbox(name)
    assert all(fw.armed and fw.bridge_on and not fw.faults for fw in emulator.firmwares)
    assert worst < 0.005 and plant.warnings() == {}
    assert min(plate[20:]) == pytest.approx(max(plate[20:]), rel=0.01)  # steady on the plate
    assert plate[-1] == pytest.approx(STAND_PRELOAD_N, rel=0.05)
    # The motors hold the springs' deflection: current = holding torque / (K_T N).
    k_t_n = plant.params.hyposea.k_t_nm_per_a * plant.params.hyposea.gear_ratio
    for k, tau in enumerate(holding):
        assert plant.actuator(k).current_a == pytest.approx(tau / k_t_n, rel=0.1)


def test_without_position_feedback_the_leg_lets_go_of_the_plate() -> None:
    # What the test above rules out: armed with a zero P gain the springs unwind and the
    # plate loses most of the preload within 2 s; with the bridges open the leg collapses.
    emulator, plant = _stand()
    host = arm_boards(emulator, "hold")
    for k, fw in enumerate(emulator.firmwares):
        host.send(k, ConfigWrite(9, replace(fw.config, pos_p_gain=0)))
    emulator.run_for(2.0)
    assert plant.ground_reaction_n() < 0.6 * STAND_PRELOAD_N
    open_bridges, loose = _stand()
    home = loose.joint_angles()
    open_bridges.run_for(1.0)
    assert max(abs(a - b) for a, b in zip(loose.joint_angles(), home, strict=True)) > 0.1


def test_the_foot_touches_the_plate_with_the_contact_time_constant_the_model_states() -> None:
    """MuJoCo mixes the foot's and the plate's solref: the contact's is their mean, 12.5 ms,
    which ``mjcf.FOOT_CONTACT_TIMECONST_S`` names (not the foot geom's own 5 ms)."""
    from backend.robot.mjcf import FOOT_CONTACT_TIMECONST_S, FOOT_SOLREF_TIMECONST_S

    emulator, plant = _stand()
    arm_boards(emulator)
    emulator.run_for(0.2)
    m, d = plant.model, plant.data
    foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot")
    plate = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "force_plate")
    contacts = [d.contact[i] for i in range(d.ncon)]
    touching = [c for c in contacts if {int(c.geom1), int(c.geom2)} == {foot, plate}]
    assert touching, "the foot rests on the plate"
    assert m.geom_solref[foot][0] == FOOT_SOLREF_TIMECONST_S
    assert abs(FOOT_CONTACT_TIMECONST_S - 0.0125) < 1e-15
    for contact in touching:
        assert contact.solref[0] == pytest.approx(FOOT_CONTACT_TIMECONST_S, rel=1e-12)
