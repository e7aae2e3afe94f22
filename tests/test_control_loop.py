"""The pieces of one stand control tick: sensing, the contact-force estimate, the torque loop's
board commands, and the refusals of ``jimi control``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control import ControlError
from backend.control.controllers import CONTROLLERS, ControllerOptions, make_controller
from backend.control.names import TaskName
from backend.control.sea import TorqueLoop, reachable_torque_nm
from backend.control.sensing import LegReading, LegSensing, contact_force_estimate
from backend.control.stand import sea_leg
from backend.hyposea import HypoSeaParams, spring_torque
from console.cli import main
from console.control_run import ControlRunError, check_request
from drivers.messages import COUNTS_PER_RAD, InputMode, Telemetry

PARAMS = HypoSeaParams()


def _telemetry(twin_counts: int, deflection_counts: int) -> Telemetry:
    values = dict.fromkeys(Telemetry.__dataclass_fields__, 0)
    values.update(temp_c=25.0, twin_pos=twin_counts, deflection=deflection_counts)
    return Telemetry(**values)  # type: ignore[arg-type]


def test_the_torque_loop_sends_the_rotor_angle_whose_spring_gives_the_torque() -> None:
    loop = TorqueLoop(PARAMS)
    q = np.array([-0.54, 1.4])
    tau = np.array([3.5, -1.25])
    hip, knee = loop.commands(tau, q)
    assert hip.mode == knee.mode == InputMode.POSITION
    for command, q_l, wanted in ((hip, q[0], tau[0]), (knee, q[1], tau[1])):
        q_e = command.position / COUNTS_PER_RAD / PARAMS.gear_ratio - q_l
        got = spring_torque(q_e, PARAMS.spring_k_n_per_m, PARAMS.spring_r_m, PARAMS.pretension_m)
        # One count of rotor is 1e-5 / 17 rad of spring: the torque is exact to about 1e-5 Nm.
        assert got == pytest.approx(wanted, abs=2e-5)
    assert loop.saturations == 0
    too_much = 2.0 * reachable_torque_nm(PARAMS)
    loop.commands([too_much, 0.0], q)  # clamped, counted, never raised inside a loop
    assert loop.saturations == 1
    with pytest.raises(ControlError, match="hip, knee"):
        loop.commands([1.0, 2.0, 3.0], q)


def test_the_loops_commands_are_its_setpoints_tick_after_tick() -> None:
    """``commands`` (the tick's lean path) sends exactly the counts ``setpoints`` gives, over
    a torque sweep that starts each inversion from the last one and crosses saturation."""
    lean, full = TorqueLoop(PARAMS), TorqueLoop(PARAMS)
    q = (-0.54, 1.4)
    peak = reachable_torque_nm(PARAMS)
    for tau in np.linspace(-1.2 * peak, 1.2 * peak, 401).tolist():
        hip, knee = lean.commands((tau, -0.5 * tau), q)
        want = full.setpoints((tau, -0.5 * tau), q)
        assert (hip.position, knee.position) == (want[0].counts, want[1].counts)
    assert lean.saturations == full.saturations > 0
    with pytest.raises(ControlError, match="finite"):
        lean.commands((float("nan"), 0.0), q)


def test_sensing_differentiates_the_link_encoders_on_board_time() -> None:
    sensing = LegSensing(PARAMS)
    speed = np.array([0.8, -1.5])  # rad/s
    reading = None
    for k in range(200):
        q = np.array([0.1, 1.2]) + speed * k * 1e-3
        counts = np.round(q * COUNTS_PER_RAD).astype(int)
        reading = sensing.read(_telemetry(counts[0], 2000), _telemetry(counts[1], -500), k * 1000)
    assert reading is not None
    assert reading.t_s == pytest.approx(0.199)
    np.testing.assert_allclose(reading.v, speed, atol=0.02)
    k, r, p = PARAMS.spring_k_n_per_m, PARAMS.spring_r_m, PARAMS.pretension_m
    np.testing.assert_allclose(
        reading.spring_torque_nm, [spring_torque(0.02, k, r, p), spring_torque(-0.005, k, r, p)]
    )


def test_the_contact_force_estimate_inverts_the_static_balance() -> None:
    """At rest g = tau_e + J_c^T f: the estimate recovers f from the spring torques."""
    leg = sea_leg(PARAMS)
    q = np.array([-0.54, 1.4])
    offset = (0.0, -0.02)
    from backend.control.compliance import contact_jacobian

    force = np.array([-7.0, 40.0])
    tau = leg.gravity(q) - contact_jacobian(leg, q, offset).T @ force
    reading = LegReading(0.0, 1e-3, q, np.zeros(2), tau)
    np.testing.assert_allclose(contact_force_estimate(leg, reading, offset), force, atol=1e-9)


def test_unknown_or_mismatched_requests_are_refused_with_what_is_allowed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(ControlRunError, match="known:"):
        check_request("stand", "pidd", "line")
    with pytest.raises(ControlRunError, match="its tasks: \\['press', 'scrape'\\]"):
        check_request("stand", "hybrid", "line")
    with pytest.raises(ControlRunError, match="run on"):
        check_request("bench", "pd", "line")
    with pytest.raises(ControlError, match="model_error"):
        ControllerOptions(model_error=math.nan)
    assert main(["control", "--controller", "force", "--task", "swing", "--headless"]) == 2
    assert "does not run task 'swing'" in capsys.readouterr().err
    leg = sea_leg(PARAMS)
    with pytest.raises(ControlError, match="unknown controller"):
        make_controller("nope", TaskName.HOLD, leg, ControllerOptions())


def test_help_lists_every_controller_and_task(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["control", "--help"])
    text = capsys.readouterr().out
    for name in CONTROLLERS:
        assert name in text
    for task in TaskName:
        assert task.value in text
    assert "10 cm line forward in 1 s" in text  # each task says what it does
