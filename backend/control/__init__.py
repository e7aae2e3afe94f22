"""Controllers of the leg on the test stand (step 6): trajectories, joint-space and Cartesian
control, compliance and force control, and the HypoSEA torque loop underneath.

``trajectory`` plans motions; ``leg`` wraps the pinocchio model of the stand leg (2-link arm);
``joint``, ``cartesian`` and ``compliance`` are the control laws (pure functions, frozen
inputs and outputs); ``sea`` turns joint torques into rotor setpoints for the boards;
``names`` lists tasks and controllers, ``controllers`` binds the laws to those names and
``stand`` runs one tick from telemetry to commands.

The names below load on first use: ``backend.control.names`` (what the command line lists)
must not pull in pinocchio.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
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

_WHERE = {
    "ControlError": "backend.control.errors",
    "StandLeg": "backend.control.leg",
    "scaled_description": "backend.control.leg",
    "Polynomial": "backend.control.trajectory",
    "TrajectorySample": "backend.control.trajectory",
    "blended_path": "backend.control.trajectory",
    "cubic": "backend.control.trajectory",
    "quintic": "backend.control.trajectory",
    "via_point_path": "backend.control.trajectory",
}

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


def __getattr__(name: str) -> Any:
    """Load an exported name from its module on first use."""
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'backend.control' has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), name)
