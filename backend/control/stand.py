"""One control tick of the leg on the stand, from telemetry to board commands.

The Knee and Hip frames become a ``LegReading``; the task gives the reference; the named
controller computes the joint torques; the HypoSEA torque loop (``sea.TorqueLoop``) turns
them into rotor position setpoints sent as POSITION-mode COMMANDs. The same object runs over
UDP (``console.control_run``) and on the headless emulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from backend.control.controllers import ControllerOptions, make_controller
from backend.control.leg import FloatArray, StandLeg, frozen
from backend.control.sea import TorqueLoop
from backend.control.sensing import LegReading, LegSensing
from backend.control.tasks import Reference, StandTask, TaskScore
from backend.hyposea import HypoSeaParams
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from drivers.frozen import quick_constructor
from drivers.messages import Command, Telemetry

#: Board names as the stand's emulator and the real leg call them.
HIP_BOARD: Final = "Hip"
KNEE_BOARD: Final = "Knee"


def sea_leg(params: HypoSeaParams, model_error: float = 1.0) -> StandLeg:
    """The leg's link-side model: the rotors have their own degrees of freedom behind the
    springs, so their inertia is not reflected onto the joints."""
    desc = jimi_description(sea=params, reflect_rotor=False)
    scenario = Scenario(Mount.STAND)
    if model_error == 1.0:
        return StandLeg(JimiDynamics(desc, scenario))
    return StandLeg.build(desc, scenario, model_error=model_error)


@dataclass(frozen=True, slots=True)
class StandTick:
    """What one tick computed."""

    reading: LegReading
    """The leg's state the controller saw."""
    reference: Reference
    """What the task wanted."""
    torque_nm: FloatArray
    """(hip, knee) torques the controller asked for."""
    hip: Command
    """COMMAND for the Hip board."""
    knee: Command
    """COMMAND for the Knee board."""


#: Built on every tick (plain stores, not object.__setattr__ per field).
_stand_tick = quick_constructor(StandTick)


class StandLoop:
    """A controller on a task, from the first frames' pose; call ``step`` on every frame."""

    __slots__ = (
        "controller",
        "leg",
        "model",
        "name",
        "options",
        "score",
        "sensing",
        "sensing_time_s",
        "task",
        "torque_loop",
    )

    def __init__(
        self,
        controller: str,
        task: str,
        params: HypoSeaParams,
        hip: Telemetry,
        knee: Telemetry,
        options: ControllerOptions | None = None,
    ) -> None:
        opts = ControllerOptions() if options is None else options
        self.name = controller
        self.options = opts
        self.leg = sea_leg(params)
        """The true kinematics and dynamics (sensing, task, scoring)."""
        self.model = self.leg if opts.model_error == 1.0 else sea_leg(params, opts.model_error)
        """What the controller believes."""
        q0 = np.array([hip.twin_pos, knee.twin_pos], dtype=np.float64) * 1e-5
        self.task = StandTask(task, self.leg, q0)
        self.controller = make_controller(controller, self.task.name, self.model, opts)
        if self.task.scores_joints or getattr(self.controller, "joint_space", False):
            self.task.plan_joints()
        self.sensing = LegSensing(params)
        self.torque_loop = TorqueLoop(params)
        self.score = TaskScore(self.task)
        self.sensing_time_s = 0.0
        """Task time of the latest reading [s]."""

    @property
    def duration_s(self) -> float:
        """How long the task runs."""
        return self.task.duration_s

    def step(self, hip: Telemetry, knee: Telemetry, board_time_us: int) -> StandTick:
        """One tick on the latest frame of each board (``board_time_us``: the newer stamp)."""
        reading = self.sensing.read(hip, knee, board_time_us)
        self.sensing_time_s = reading.t_s
        ref = self.task.reference(reading.t_s)
        tau = self.controller.torque(reading, self.task, ref)
        if tau.flags.writeable or tau.shape != (2,):
            tau = frozen(tau)  # a law's own read-only 2-vector is kept as it is
        t0, t1 = tau.tolist()
        if not (math.isfinite(t0) and math.isfinite(t1)):
            # Never send a non-finite torque: hold the springs as they are instead.
            tau = reading.spring_torque_nm
            t0, t1 = tau.tolist()
        q0, q1 = reading.q.tolist()
        cmd_hip, cmd_knee = self.torque_loop.commands((t0, t1), (q0, q1))
        return _stand_tick(reading, ref, tau, cmd_hip, cmd_knee)
