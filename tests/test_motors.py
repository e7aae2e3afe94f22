"""Motor builds (``sim.motors``): the winding and the firmware built for it, chosen together.

Costs about 20 s: a 3 s and a 2 s table-motor hop and a squat jump on the boom, and a few
hundred bench steps."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from backend.balance.gait import HopCommand
from backend.balance.metrics import HopRecorder
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, HypoSeaParams, rotor_joint_speed_rad_s
from console.cli import main as jimi
from console.hop_run import _local_loop, run_jump, run_local
from console.hop_setup import HopRunError, hop_board_config, hop_controller, hop_params
from drivers.client import connect
from drivers.errors import BoardRefused
from drivers.messages import BoardConfig, Command, ErrorCode, Fault, InputMode, MsgType, Request
from sim.control import FirmwareConstants
from sim.emulator import Emulator, LocalHost
from sim.errors import SimError
from sim.firmware import Firmware
from sim.flash import FlashStore
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapSettings, MocapStream
from sim.motors import MOTORS, PANEL, TABLE, Motor, motor, rewound
from sim.params import TrueParams
from sim.server import EmulatorServer
from tests.test_firmware import Board


def test_the_panel_build_is_the_emulators_default_motor_and_firmware() -> None:
    assert PANEL.truth(HypoSeaParams()) == HypoSeaParams()
    assert PANEL.firmware() == FirmwareConstants()
    assert hop_board_config(5).current_limit_ma == BoardConfig().current_limit_ma == 12_000
    assert hop_board_config(5).pos_p_gain == 1_000_000
    assert hop_params(PANEL) == hop_params()


def test_the_table_build_meets_both_table_figures_with_the_panels_copper() -> None:
    sea = TABLE.truth(HypoSeaParams())
    assert rotor_joint_speed_rad_s(sea) >= JOINT_SPEED_LIMIT_RAD_S  # 10.76 rad/s no-load
    assert TABLE.hop_torque_nm() == pytest.approx(65.0, abs=0.1)
    # Rewound: the same heat for the same torque, the same electrical time constant.
    assert TABLE.k_t_nm_per_a**2 / TABLE.r_ohm == pytest.approx(PANEL.k_t_nm_per_a**2 / PANEL.r_ohm)
    assert TABLE.l_h / TABLE.r_ohm == pytest.approx(PANEL.l_h / PANEL.r_ohm)
    # The same rotor stiffness in the hop (K_T P / R): P 466 667 for the panel's 1e6.
    stiffness = TABLE.k_t_nm_per_a * TABLE.hop_pos_p_gain / TABLE.r_ohm
    assert stiffness == pytest.approx(PANEL.k_t_nm_per_a * PANEL.hop_pos_p_gain / PANEL.r_ohm)
    # The panel's 20 A range top x 0.3 / 0.14 = 42.86 A, rounded down: no more current, so no
    # more heat, than the panel's rating allows.
    assert TABLE.current_limit_max_ma == 42_000
    fw = TABLE.firmware()
    assert (fw.k_t_nm_per_a, fw.r_ohm) == (TABLE.k_t_nm_per_a, TABLE.r_ohm)
    assert fw.current_kp_v_per_a == pytest.approx(TABLE.l_h * 1000.0)
    assert fw.current_ki_v_per_as == pytest.approx(TABLE.r_ohm * 1000.0)


def test_motor_names_and_values_are_checked() -> None:
    assert motor("table") is TABLE and sorted(MOTORS) == ["panel", "table"]
    with pytest.raises(SimError, match=r"unknown motor 'mystery'; known: \['panel', 'table'\]"):
        motor("mystery")
    with pytest.raises(SimError, match="r_ohm must be a finite number > 0"):
        replace(PANEL, r_ohm=0.0)
    with pytest.raises(SimError, match="hop_current_limit_ma must lie in"):
        rewound(PANEL, "thin", 0.14, 50_000)
    with pytest.raises(SimError, match=r"current_limit_max_ma must lie in \[12000 \(the"):
        replace(PANEL, current_limit_max_ma=10_000, hop_current_limit_ma=10_000)
    with pytest.raises(SimError, match=r"43000 \(the wire's\)\], got 50000"):
        replace(PANEL, current_limit_max_ma=50_000)
    with pytest.raises(SimError, match="current_limit_max_ma must lie in"):
        rewound(PANEL, "thinner", 0.1, 27_300)  # 60 A of rating: more than the wire carries
    # Rounded down, never up: 20 A x 0.3 / 0.29 = 20.69 A gives 20 A, not 21.
    assert rewound(PANEL, "near", 0.29, 12_000).current_limit_max_ma == 20_000
    with pytest.raises(SimError, match="plain word"):
        Motor("a b", 0.3, 1.2, 0.0014, 12_000, 1_000_000, 20_000)


@pytest.mark.parametrize(
    ("build", "limit_ma", "status"),
    [
        (PANEL, 20_000, ErrorCode.OK),
        (PANEL, 20_001, ErrorCode.OUT_OF_RANGE),  # the wire allows it; this motor does not
        (TABLE, 27_300, ErrorCode.OK),
        (TABLE, 42_000, ErrorCode.OK),
        (TABLE, 42_001, ErrorCode.OUT_OF_RANGE),
        (TABLE, 43_001, ErrorCode.OUT_OF_RANGE),  # beyond the wire's range too
    ],
)
def test_a_board_accepts_current_limits_up_to_its_motors_rating(
    build: Motor, limit_ma: int, status: ErrorCode
) -> None:
    board = Board(constants=replace(build.firmware(), current_noise_a=0.0))
    before = board.fw.config
    ack = board.configure(current_limit_ma=limit_ma)
    assert ack.status == status
    if status == ErrorCode.OK:
        assert board.fw.config.current_limit_ma == limit_ma
    else:
        assert ack.field_name == "current_limit_ma"
        assert board.fw.config == before


def test_a_flash_saved_for_a_stronger_motor_is_refused(tmp_path: Path) -> None:
    FlashStore(tmp_path, "Test").save(replace(BoardConfig(), current_limit_ma=27_300))
    board = Board(FlashStore(tmp_path, "Test"))  # a panel build boots on it
    assert board.fw.faults == Fault.FLASH_CORRUPT
    assert "above this build's motor rating of 20000 mA" in board.fw.flash_error
    assert board.fw.config == BoardConfig()
    table = Firmware(
        "Test", 3, dt_s=0.0005, clock=board.clock, send=lambda *_: None,
        flash=FlashStore(tmp_path, "Test"), constants=TABLE.firmware(),
    )  # fmt: skip
    assert table.faults == 0 and table.config.current_limit_ma == 27_300


def test_load_flash_of_a_stronger_motors_config_names_the_current_limit(tmp_path: Path) -> None:
    board = Board(FlashStore(tmp_path, "Test"))  # a panel build, booted on an empty flash
    FlashStore(tmp_path, "Test").save(replace(BoardConfig(), current_limit_ma=27_300))
    before = board.fw.config
    ack = board.ack(Request(MsgType.LOAD_FLASH, 1))
    assert (ack.status, ack.field_name) == (ErrorCode.OUT_OF_RANGE, "current_limit_ma")
    assert "current_limit_ma=27300 is above this build's motor rating of 20000 mA" in (
        board.fw.flash_error
    )
    assert board.fw.config == before and board.fw.faults == 0


def test_a_refused_current_limit_says_what_the_board_allows() -> None:
    board = Board()  # a panel build: the wire allows 25 A, its motor does not
    ack = board.configure(current_limit_ma=25_000)
    text = ErrorCode(ack.status).describe(ack.field_name)
    assert text == (
        "value out of range: current_limit_ma allows 100..43000 mA, and no more than the "
        "board's own motor is rated for (20000 mA on the default K_T 0.3 Nm/A build)"
    )
    assert ErrorCode.OUT_OF_RANGE.describe("bcast_period") == (
        "value out of range: bcast_period allows 1..2000 half-ms"
    )
    assert ErrorCode.OUT_OF_RANGE.describe(None) == "value out of range"
    assert ErrorCode.FLASH_EMPTY.describe("current_limit_ma") == "no valid config saved in flash"


async def test_the_driver_tells_the_operator_the_refused_limit_and_the_rating(
    tmp_path: Path,
) -> None:
    # What the page shows (ConsoleError carries the BoardRefused text): a 20 A board over UDP.
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        async with connect(host, port) as client:
            config = await client.request_config()
            with pytest.raises(BoardRefused) as refused:
                await client.write_config(replace(config, current_limit_ma=25_000))
    assert refused.value.field == "current_limit_ma"
    assert str(refused.value) == (
        "board refused config write: value out of range: current_limit_ma allows "
        "100..43000 mA, and no more than the board's own motor is rated for (20000 mA on the "
        "default K_T 0.3 Nm/A build) (field current_limit_ma)"
    )


def _torque_mode_currents_a(build: Motor, winding: Motor, torque_nm: float) -> np.ndarray:
    """Plant current over 0.1-0.3 s of a TORQUE command on the bench [A]."""
    sea = winding.truth(HypoSeaParams())
    emulator = Emulator("bench", params=TrueParams(hyposea=sea), constants=build.firmware())
    host = LocalHost(emulator)
    config = replace(BoardConfig(), input_mode=InputMode.TORQUE, current_limit_ma=20_000)
    host.arm(0, replace(config, watchdog_ms=1_000))  # 0.3 s of one command
    host.send(0, Command(int(InputMode.TORQUE), 0, torque_nm, 0))
    currents = []
    for n in range(600):
        emulator.step()
        if n >= 200:
            currents.append(emulator.plant.sense(0).current_a)
    assert emulator.firmwares[0].faults == 0
    return np.array(currents)


def test_only_the_firmware_built_for_the_winding_delivers_the_commanded_torque() -> None:
    # The table winding needs 5 Nm / (0.14 x 17) = 2.1 A, and its build holds it.
    matched = _torque_mode_currents_a(TABLE, TABLE, 5.0)
    assert TABLE.k_t_nm_per_a * 17 * np.median(matched) == pytest.approx(5.0, rel=0.05)
    assert matched.std() < 0.5
    # A panel build on it feeds forward a back-EMF of 0.3 V s/rad from the last tick's speed,
    # twice the winding's: the loop swings from full duty to full negative duty every tick,
    # +-23 A around nothing (measured 23.4 A r.m.s., median 0). Hence a build changes both.
    mismatched = _torque_mode_currents_a(PANEL, TABLE, 5.0)
    assert abs(np.median(mismatched)) < 1.0
    assert mismatched.std() > 15.0


def test_a_table_motor_hop_drives_currents_beyond_the_panel_limit() -> None:
    peak = {"a": 0.0}
    ticks: dict[str, list[float]] = {"knee": [], "hip": []}

    def watch(_out: object, plant: JimiSeaPlant) -> None:
        peak["a"] = max(peak["a"], abs(plant.actuator(KNEE).current_a))
        ticks["knee"].append(plant.actuator(KNEE).current_a)
        ticks["hip"].append(plant.actuator(HIP).current_a)

    report = run_local("boom", 3.0, HopCommand(), motor=TABLE, on_tick=watch)
    # The currents an observer samples once per controller tick (every other plant step).
    knee_a = np.array(ticks["knee"])
    hip_a = np.array(ticks["hip"])
    assert not report["fell"] and report["faults"] == {"Knee": 0, "Hip": 0}
    assert report["motor"]["name"] == "table"
    assert report["motor"]["no_load_joint_speed_rad_s"] > JOINT_SPEED_LIMIT_RAD_S
    assert report["motor"]["limit_torque_nm"] == pytest.approx(64.974)
    # The knee's stance torque (tens of Nm) takes more than the panel's 12 A at K_T 0.14, and
    # the board's limiter holds it within the build's 27.3 A (Overcurrent at 1.25 x).
    assert 13.0 < peak["a"] <= 1.25 * 27.3
    # The drives over the run: r.m.s. below the peak, its copper loss, a winding warmed.
    drives = report["motor"]
    rms = drives["current_rms_a"]["knee"]
    assert 1.0 < rms < peak["a"]
    # The report's r.m.s. over every step against the r.m.s. of the per-tick sample.
    for joint, sample in (("knee", knee_a), ("hip", hip_a)):
        sampled_rms = float(np.sqrt(np.mean(sample**2)))
        assert drives["current_rms_a"][joint] == pytest.approx(sampled_rms, rel=0.03)
        assert drives["copper_loss_w"][joint] == pytest.approx(
            TABLE.r_ohm * sampled_rms**2, rel=0.06
        )
    assert drives["winding_end_c"]["knee"] > HypoSeaParams().ambient_c
    assert 0.0 <= drives["full_bus_fraction"]["hip"] <= drives["full_bus_fraction"]["knee"] < 1.0


def test_full_bus_steps_are_counted_against_the_bus_the_step_was_driven_from() -> None:
    # Two seconds of the table motor's boom hop, the loop of ``run_local``; the emulator's
    # step wrapped to count, independently of the report, the steps whose voltage was the
    # bus as it stood when the step began (the bus moves by 0.05 ohm x di over a step).
    emulator = Emulator("boom", params=hop_params(TABLE), constants=TABLE.firmware())
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    drives = (plant.actuator(KNEE), plant.actuator(HIP))
    counted = [0, 0]
    steps = [0]
    step = emulator.step

    def counting_step() -> None:
        buses = [d.v_bus_v for d in drives]
        step()
        steps[0] += 1
        for k, (drive, bus) in enumerate(zip(drives, buses, strict=True)):
            if drive.voltage_v is not None and abs(drive.voltage_v) >= 0.999 * bus:
                counted[k] += 1

    emulator.step = counting_step  # type: ignore[method-assign]
    ctrl = hop_controller("boom", plant.params.hyposea, HopCommand(), None)
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=ctrl.dyn.total_mass_kg)
    stream = MocapStream(plant.body_pose, MocapSettings(seed=0))
    fell, truth = _local_loop(emulator, ctrl, 2.0, stream, recorder, 1, None, motor=TABLE)
    assert not fell and steps[0] == round(2.0 / plant.dt)
    fraction = truth.drive_summary()["full_bus_fraction"]
    assert counted[0] > 0 and counted[1] > 0  # both drives reach the full bus
    assert fraction == {"knee": counted[0] / steps[0], "hip": counted[1] / steps[0]}


def test_a_motor_other_than_the_panels_refuses_params_with_another_winding() -> None:
    with pytest.raises(HopRunError, match="params give the plant a winding other than motor"):
        run_local("boom", 1.0, motor=TABLE, params=hop_params(PANEL))


def test_the_boom_jump_with_the_table_motor_keeps_the_cap_and_the_bound() -> None:
    # The faster rotor does not lift the jump's 10.6 rad/s cap on the push, and the rise stays
    # within the model's bound for that cap (the panel motor's boom jump rises 0.194 m).
    report = run_jump("boom", motor=TABLE)
    assert not report["fell"] and report["motor"]["name"] == "table"
    assert max(report["push_peak_speed_rad_s"].values()) <= JOINT_SPEED_LIMIT_RAD_S
    assert 0.2 < report["jump_height_m"] <= report["bound"]["height_m"]
    assert report["motor"]["current_rms_a"]["knee"] > 0.0


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["hop", "--motor", "mystery", "--transport", "local"], "--motor must be one of"),
        (["hop", "--motor", "table", "--transport", "udp"], "--motor table needs --transport"),
        (["jump", "--motor", "mystery"], "--motor must be one of"),
    ],
)
def test_cli_refuses_a_motor_it_cannot_run(argv: list[str], says: str, capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(argv) == 2
    assert says in capsys.readouterr().err
