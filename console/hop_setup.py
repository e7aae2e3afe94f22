"""What a hop run needs before it touches a plant: the boards' hop config, the plant's hop
parameters, the controller, the telemetry as the controller's joint samples, and the checks
of a run's request.

Shared by ``jimi hop``/``jimi jump`` (console/hop_run.py), their UDP transport and the
console's hop panel, whose controller runs in a process of its own: that process imports
this, never the simulator (MuJoCo alone is some 0.7 s of its start). The motion capture's
socket is here too, for that process and the 3D twin.
"""

from __future__ import annotations

import math
import socket
from dataclasses import replace
from typing import Final

from backend.balance.controller import HopController
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.state import JointSample
from backend.hyposea import HypoSeaParams
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from console.errors import ConsoleError
from drivers.messages import COUNTS_PER_RAD, BoardConfig, InputMode, Telemetry
from sim.motors import PANEL, Motor
from sim.params import TrueParams

SCENARIOS: Final = ("jimi", "boom")
#: Spring pretension of both HypoSEAs when hopping (the HypoSEA-v2 allows 0 to 20 mm).
HOP_PRETENSION_M: Final = 0.020


class HopRunError(ConsoleError):
    """A hop or jump run was asked for something it cannot do."""

    def __init__(self, message: str) -> None:
        super().__init__("HOP_RUN", message)


def hop_board_config(position: int, motor: Motor = PANEL) -> BoardConfig:
    """POSITION mode with a stiff rotor loop (the spring is the compliance) at 1 kHz telemetry.

    The panel motor's P = 1e6: 0.01 rad of rotor error asks for the full bus; the current
    limiter then holds 12 A (61 Nm at the joint); ``motor`` gives both. The 500 ms watchdog
    stops the robot if the host goes quiet (a loaded machine can starve the host for a
    hundred milliseconds; the client heartbeats every 50 ms besides).
    """
    return replace(
        BoardConfig(),
        input_mode=InputMode.POSITION,
        bcast_period=2,
        min_position=-50_000_000,
        max_position=50_000_000,
        pos_p_gain=motor.hop_pos_p_gain,
        pos_d_gain=0,
        desired_position=position,
        current_limit_ma=motor.hop_current_limit_ma,
        watchdog_ms=500,
        stall_ms=2_000,
    )


def joint_sample(t: Telemetry, timestamp_us: int) -> JointSample:
    """A decoded telemetry frame as the controller's joint sample."""
    return JointSample(
        timestamp_us * 1e-6,
        t.twin_pos / COUNTS_PER_RAD,
        t.deflection / COUNTS_PER_RAD,
        t.position / COUNTS_PER_RAD,
    )


def check_run(scenario: str, seconds: float) -> None:
    """Refuse a scenario other than jimi or boom, or a duration outside [1, 600] s."""
    if scenario not in SCENARIOS:
        raise HopRunError(f"--scenario must be one of {SCENARIOS}, got {scenario!r}")
    if not (math.isfinite(seconds) and 1.0 <= seconds <= 600.0):
        raise HopRunError(f"--seconds must lie in [1, 600], got {seconds!r}")


def hop_params(motor: Motor = PANEL) -> TrueParams:
    """The plant for hopping: both HypoSEAs with their springs at the full 20 mm pretension,
    and ``motor``'s winding.

    The hypocycloid is soft near zero deflection (2 r K_e p: 15 Nm/rad at the default 10 mm,
    30 at 20 mm); a touchdown loads the knee from zero in a few milliseconds, faster than a
    rotor limited to about 5 rad/s at the joint can wind it, so the stiffer start matters.
    """
    return TrueParams(hyposea=motor.truth(HypoSeaParams(pretension_m=HOP_PRETENSION_M)))


def hop_controller(
    scenario: str, sea: HypoSeaParams, command: HopCommand, gait: GaitParams | None
) -> HopController:
    """The controller for a scenario, on the elastic robot's rigid-link model."""
    mount = Mount.BOOM if scenario == "boom" else Mount.FREE
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(mount))
    # The controller's belief of the springs is the plant's truth here (no identification).
    return HopController(dyn, sea=sea, command=command, gait=gait)


def open_mocap_socket(address: tuple[str, int], user: str = "the console") -> socket.socket:
    """A non-blocking UDP socket bound to ``address``; ``ConsoleError`` (naming ``user``, who
    wanted it) if it cannot be."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(address)
    except OSError as err:
        sock.close()
        raise ConsoleError(
            "MOCAP_UNAVAILABLE",
            f"{user} cannot listen for motion capture on {address[0]}:{address[1]}: {err}",
        ) from err
    sock.setblocking(False)
    return sock
