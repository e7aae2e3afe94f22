"""The names ``jimi control`` knows, without the laws behind them: tasks, controllers, the
tasks each controller runs. Pure data, so that the command line can list them (and check a
request) without loading pinocchio; ``controllers.CONTROLLERS`` adds the laws."""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from types import MappingProxyType
from typing import Final


class TaskName(StrEnum):
    """The tasks ``jimi control --task`` knows."""

    HOLD = "hold"
    """Lift the foot 4 cm and hold it there (position regulation)."""
    LINE = "line"
    """Lift, then a 10 cm Cartesian line forward in 1 s (quintic timing)."""
    SWING = "swing"
    """Lift, then the PD study's 1.3 s quintic joint motion (hip -0.5 rad, knee +0.6 rad)."""
    PRESS = "press"
    """Press the plate with 40 N, the foot kept in place."""
    SCRAPE = "scrape"
    """Press with 40 N while sliding 10 cm forward along the plate in 1 s."""
    PUSH = "push"
    """Lift, then the plant pushes the foot with (6, 6) N: the foot's stiffness is measured."""


#: What each task does, for help texts (attribute docstrings do not exist at run time).
TASK_INFO: Final[Mapping[TaskName, str]] = MappingProxyType(
    {
        TaskName.HOLD: "lift the foot 4 cm and hold it there",
        TaskName.LINE: "lift, then a 10 cm line forward in 1 s (quintic timing)",
        TaskName.SWING: "lift, then the PD study's 1.3 s quintic joint motion",
        TaskName.PRESS: "press the plate with 40 N, the foot kept in place",
        TaskName.SCRAPE: "press with 40 N while sliding 10 cm forward along the plate in 1 s",
        TaskName.PUSH: "lift, then the plant pushes the foot with (6, 6) N: stiffness measured",
    }
)
#: Tasks with the foot on the plate (the force controllers' tasks).
CONTACT_TASKS: Final = frozenset({TaskName.PRESS, TaskName.SCRAPE})
#: Tasks of the motion controllers.
MOTION_TASKS: Final = frozenset({TaskName.HOLD, TaskName.LINE, TaskName.SWING})
_COMPLIANT: Final = frozenset({TaskName.HOLD, TaskName.PUSH})

#: The five PD variants of the direct-drive-arm study by their names, plainest first.
PD_VARIANTS: Final = (
    "pd",
    "pd_gravity",
    "pd_velocity",
    "pd_velocity_gravity",
    "pd_full_dynamics",
)

#: Every controller: name -> (what it is, the tasks it runs).
CONTROLLER_INFO: Final[Mapping[str, tuple[str, frozenset[TaskName]]]] = MappingProxyType(
    {
        "pd": ("PD study: PD on position", MOTION_TASKS),
        "pd_gravity": ("PD study: plus gravity feedforward", MOTION_TASKS),
        "pd_velocity": ("PD study: PD with velocity reference", MOTION_TASKS),
        "pd_velocity_gravity": ("PD study: velocity reference plus gravity", MOTION_TASKS),
        "pd_full_dynamics": ("PD study: plus full-dynamics feedforward", MOTION_TASKS),
        "pid": ("independent-joint PID with anti-windup", MOTION_TASKS),
        "computed_torque": (
            "model-based partitioned control (--model-error, --integral-gain)",
            MOTION_TASKS,
        ),
        "resolved_rate": ("resolved motion rate control of the foot (RMRC)", MOTION_TASKS),
        "resolved_acceleration": ("resolved acceleration control of the foot", MOTION_TASKS),
        "operational_space": ("operational-space (M_x, V_x, G_x) control", MOTION_TASKS),
        "inverse_jacobian": ("inverse-Jacobian scheme", MOTION_TASKS),
        "transpose_jacobian": ("transpose-Jacobian scheme", MOTION_TASKS),
        "stiffness": ("active stiffness -J^T K dx (--stiffness)", _COMPLIANT),
        "impedance": ("impedance on the estimated contact force (--stiffness)", _COMPLIANT),
        "force": ("explicit force control of the foot on the plate", frozenset({TaskName.PRESS})),
        "hybrid": ("hybrid position (x) / force (z) with selection matrices", CONTACT_TASKS),
    }
)


def controller_tasks(name: str) -> frozenset[TaskName]:
    """The tasks controller ``name`` runs (KeyError for an unknown name)."""
    return CONTROLLER_INFO[name][1]
