"""Shared by the control law tests: the leg on a stand high enough that the foot swings
free, and a rigid plant of it (pinocchio's forward dynamics with the joints' friction).

The laws' closed-loop equations hold exactly on this plant (the model is the plant), so the
tests of ``test_control_cartesian`` and ``test_control_compliance`` can hold them to tight
bounds; MuJoCo's stand and the HypoSEA emulator are tested elsewhere.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from backend.control import StandLeg
from backend.control.trajectory import TrajectorySample
from backend.robot import Mount, Scenario

#: The clamp 1 m up: the foot never reaches the plate.
FREE_STAND = Scenario(Mount.STAND, stand_hip_height_m=1.0)
#: Step of the rigid plant [s].
DT_S = 1e-3
#: A law of the plant's time, joint angles and velocities, giving the joint torques.
Law = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


def free_leg() -> StandLeg:
    """The leg's model on ``FREE_STAND``."""
    return StandLeg.build(scenario=FREE_STAND)


def hold(x: np.ndarray) -> TrajectorySample:
    """A reference that stays at ``x``."""
    return TrajectorySample(0.0, np.asarray(x), np.zeros(2), np.zeros(2))


class RigidLeg:
    """The rigid plant: M qdd + C qd + g + b qd = tau, semi-implicit Euler at ``DT_S``."""

    def __init__(self, leg: StandLeg) -> None:
        self.leg = leg
        self._data: Any = leg.dynamics.create_data()

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qdd under the torques ``tau`` (the joint friction acting)."""
        leg = self.leg
        qdd: np.ndarray = pin.aba(leg.dynamics.model, self._data, q, v, tau - leg.damping * v)
        return qdd

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) one step later."""
        v = v + self.acceleration(q, v, tau) * DT_S
        return q + v * DT_S, v

    def run(self, law: Law, q0: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) after ``steps`` steps of ``law`` from rest at ``q0``."""
        q, v = np.array(q0, dtype=np.float64), np.zeros(2)
        for k in range(steps):
            q, v = self.step(q, v, law(k * DT_S, q, v))
        return q, v


def stand_ticks(
    controller: str, task: str, ticks: int, friction: float | None = None, gains: Any = None
) -> tuple[Any, tuple[Any, Any], list[tuple[Any, Any, int]], list[np.ndarray]]:
    """A closed-loop run of ``controller`` on the headless stand emulator, recorded.

    Returns the emulator's parameters, the (hip, knee) frames the task was planned from,
    every tick's (hip, knee, board time [us]) frames and the torques the tick computed, so
    that a second implementation can be replayed on the same frames (``friction``: the
    plate's Coulomb coefficient, set on the plant and the law; ``gains``: assigned to the
    controller's ``gains`` before the first tick).
    """
    from dataclasses import replace

    from backend.control.controllers import ControllerOptions
    from backend.control.stand import StandLoop
    from console.stand_run import PHYSICS_HZ, RUN_CONFIG
    from drivers.messages import Heartbeat
    from sim.emulator import Emulator, LocalHost

    emulator = Emulator("stand", physics_hz=PHYSICS_HZ)
    if friction is not None:
        emulator.plant.model.geom_friction[:, 0] = friction
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, replace(RUN_CONFIG, desired_position=fw.loop.position))
    host.drain()
    knee_fw, hip_fw = emulator.firmwares
    params = emulator.params.hyposea
    options = ControllerOptions(plate_friction=friction)
    start = hip_fw.telemetry(), knee_fw.telemetry()
    loop = StandLoop(controller, task, params, *start, options)
    if gains is not None:
        loop.controller.gains = gains
    steps = round(RUN_CONFIG.bcast_period * 0.5e-3 * PHYSICS_HZ)
    frames: list[tuple[Any, Any, int]] = []
    torques: list[np.ndarray] = []
    for k in range(ticks):
        for _ in range(steps):
            emulator.step()
        host.drain()
        hip, knee = hip_fw.telemetry(), knee_fw.telemetry()
        stamp = emulator.steps * emulator.dt_ns // 1000
        out = loop.step(hip, knee, stamp)
        frames.append((hip, knee, stamp))
        torques.append(out.torque_nm)
        host.send(1, out.hip)
        host.send(0, out.knee)
        if k % 100 == 0:
            host.send(0, Heartbeat(hold=True))
            host.send(1, Heartbeat(hold=True))
    return params, start, frames, torques
