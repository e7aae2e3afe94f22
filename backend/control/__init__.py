"""Controllers of the leg on the test stand (step 6): trajectories, joint-space and Cartesian
control, compliance and force control, and the HypoSEA torque loop underneath.

``trajectory`` plans motions; ``leg`` wraps the pinocchio model of the stand leg (2-link arm);
``joint``, ``cartesian`` and ``compliance`` are the control laws (pure functions, frozen
inputs and outputs); ``sea`` turns joint torques into rotor setpoints for the boards.
"""

from backend.control.errors import ControlError
from backend.control.leg import StandLeg, scaled_description
from backend.control.trajectory import (
    Polynomial,
    TrajectorySample,
    blended_path,
    cubic,
    quintic,
    via_point_path,
)

__all__ = [
    "ControlError",
    "Polynomial",
    "StandLeg",
    "TrajectorySample",
    "blended_path",
    "cubic",
    "quintic",
    "scaled_description",
    "via_point_path",
]
