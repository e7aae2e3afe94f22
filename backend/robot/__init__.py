"""JIMI's robot model: one description, MJCF/URDF generators and pinocchio dynamics.

``description`` holds geometry and inertia; ``scenario`` the mounts (free, boom, stand);
``mjcf`` and ``urdf`` write model text (MuJoCo is never imported here); ``dynamics`` and
``inverse_dynamics`` are the pinocchio side; ``export`` writes ``sim/models``.
"""

from backend.robot.description import JimiDescription, Variant, jimi_description
from backend.robot.dynamics import DynamicsTerms, JimiDynamics
from backend.robot.errors import RobotModelError
from backend.robot.inverse_dynamics import (
    FlightSolution,
    StanceSolution,
    flight_inverse_dynamics,
    stance_inverse_dynamics,
)
from backend.robot.scenario import Mount, Scenario

__all__ = [
    "DynamicsTerms",
    "FlightSolution",
    "JimiDescription",
    "JimiDynamics",
    "Mount",
    "RobotModelError",
    "Scenario",
    "StanceSolution",
    "Variant",
    "flight_inverse_dynamics",
    "jimi_description",
    "stance_inverse_dynamics",
]
