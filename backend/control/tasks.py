"""The tasks of the stand: what the foot should do over time, and how well it was done.

Every task starts where the leg is (the foot resting on the force plate at the stand's home)
and is written relative to that start, so it fits any clamp height. Motions in the air first
lift the foot ``LIFT_M`` off the plate. A task gives the controllers a foot reference (and a
joint reference, converted by inverse kinematics or forward kinematics as needed), the normal
force wanted on the plate, and the push the plant applies to the foot (``push``); a
``TaskScore`` turns the run into errors with units in their names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from backend.control.cartesian import inverse_kinematics, joint_reference
from backend.control.errors import ControlError
from backend.control.leg import FloatArray, StandLeg, frozen
from backend.control.names import CONTACT_TASKS, TaskName
from backend.control.sensing import LegReading
from backend.control.trajectory import Polynomial, TrajectorySample, quintic
from drivers.frozen import quick_constructor

#: How far the motion tasks lift the foot off the plate first [m].
LIFT_M: Final = 0.04
#: Time the lift takes, and when the task proper starts [s].
LIFT_S: Final = 0.5
START_S: Final = 1.0
#: The Cartesian line: 10 cm forward in 1 s.
LINE_M: Final = 0.10
LINE_S: Final = 1.0
#: The joint motion of the PD study: hip -0.5 rad, knee +0.6 rad in 1.3 s (the foot rises).
SWING_RAD: Final = (-0.5, 0.6)
SWING_S: Final = 1.3
#: The pressing force on the plate, reached over ``LIFT_S`` [N].
PRESS_N: Final = 40.0
#: The push on the foot in the ``push`` task, world (x, z) [N], ramped in over 0.2 s.
PUSH_N: Final = (6.0, 6.0)
PUSH_RAMP_S: Final = 0.2
#: Step of the planned joint conversion of the foot plan [s].
GRID_S: Final = 1e-3
#: Time left after the motion for the tail of the error to show [s].
SETTLE_S: Final = 0.5
_NO_PUSH: Final = frozen(np.zeros(2))


def _ramp(t_s: float, t0_s: float, duration_s: float) -> float:
    """0 before t0, a quintic rise to 1 over ``duration_s``, then 1."""
    s = min(max((t_s - t0_s) / duration_s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@dataclass(frozen=True, slots=True)
class Reference:
    """What one task wants at one time."""

    foot: TrajectorySample
    """Foot centre (x, z) in world, with velocity and acceleration."""
    normal_force_n: float
    """The plate's push on the foot wanted (+z) [N]; 0 in the air."""
    push_n: FloatArray
    """External force the plant applies to the foot, world (x, z) [N]."""


#: Built on every tick (plain stores, not object.__setattr__ per field).
_reference = quick_constructor(Reference)


class StandTask:
    """One task planned from the leg's start pose; samples references (and joint ones)."""

    __slots__ = (
        "_grid",
        "_joint",
        "_joint_memo",
        "_memo",
        "_q_guess",
        "_stages",
        "duration_s",
        "leg",
        "measure_from_s",
        "name",
        "start",
    )

    def __init__(self, name: str, leg: StandLeg, q_start: npt.ArrayLike) -> None:
        try:
            self.name = TaskName(name)
        except ValueError:
            raise ControlError(
                f"unknown task {name!r}; known: {[t.value for t in TaskName]}"
            ) from None
        self.leg = leg
        q0 = np.asarray(q_start, dtype=np.float64)
        if q0.shape != (2,) or not np.isfinite(q0).all():
            raise ControlError(f"start pose must be finite (hip, knee), got {q_start!r}")
        self.start: FloatArray = leg.foot(q0)
        """Foot centre at the start, world (x, z)."""
        self._q_guess = q0
        # The last reference and joint reference: a tick asks for both more than once.
        self._memo: tuple[float, Reference] | None = None
        self._joint_memo: tuple[float, TrajectorySample] | None = None
        up = self.start + np.array([0.0, LIFT_M])
        lift = quintic(self.start, up, LIFT_S)
        self._joint: Polynomial | None = None
        self._grid: FloatArray | None = None
        self.measure_from_s = START_S
        """Errors count from here (the lift or the loading of the plate is over)."""
        stages: list[Polynomial] = [lift]
        if self.name is TaskName.LINE:
            stages.append(quintic(up, up + np.array([LINE_M, 0.0]), LINE_S, t0_s=START_S))
        elif self.name is TaskName.SCRAPE:
            ahead = self.start + np.array([LINE_M, 0.0])
            stages = [
                quintic(self.start, self.start, LIFT_S),
                quintic(self.start, ahead, LINE_S, t0_s=START_S),
            ]
        elif self.name is TaskName.PRESS:
            stages = [quintic(self.start, self.start, LIFT_S)]
        elif self.name is TaskName.SWING:
            q_up = inverse_kinematics(leg, up, q0)
            self._joint = quintic(q_up, q_up + np.array(SWING_RAD), SWING_S, t0_s=START_S)
        self._stages = stages
        motion = {TaskName.LINE: LINE_S, TaskName.SCRAPE: LINE_S, TaskName.SWING: SWING_S}
        self.duration_s = START_S + motion.get(self.name, 1.0) + SETTLE_S
        """Length of the run [s]."""

    @property
    def contact(self) -> bool:
        """The foot stays on the plate (force tasks)."""
        return self.name in CONTACT_TASKS

    def _foot_plan(self, t_s: float) -> TrajectorySample:
        stages = self._stages
        for stage in reversed(stages):
            if t_s >= stage.t_start_s:
                return stage.sample(t_s)
        return stages[0].sample(t_s)

    def reference(self, t_s: float) -> Reference:
        """The foot reference, normal force and push at ``t_s``."""
        memo = self._memo
        if memo is not None and memo[0] == t_s:
            return memo[1]
        if self._joint is not None and t_s >= self._joint.t_start_s:
            foot = self._forward(self._joint.sample(t_s))
        else:
            foot = self._foot_plan(t_s)
        force = PRESS_N * _ramp(t_s, 0.0, LIFT_S) if self.contact else 0.0
        push = _NO_PUSH
        if self.name is TaskName.PUSH:
            push = frozen(np.array(PUSH_N) * _ramp(t_s, START_S, PUSH_RAMP_S))
        ref = _reference(foot, force, push)
        self._memo = (t_s, ref)
        return ref

    @property
    def scores_joints(self) -> bool:
        """The score of this task needs the joint reference (``hold`` and ``swing``)."""
        return self.name in (TaskName.HOLD, TaskName.SWING)

    def plan_joints(self) -> None:
        """Convert the foot plan to joints once, on a ``GRID_S`` grid, by inverse kinematics.

        Trajectory generation belongs to the planner, not the servo tick: the joint laws
        then interpolate the plan (1 ms steps: a position error of acc dt^2 / 8, below
        1e-7 rad) instead of solving the inverse kinematics every tick.
        """
        if self._grid is not None:
            return
        count = math.ceil(self.duration_s / GRID_S) + 2
        grid = np.zeros((count, 3, 2))  # per step: position, velocity, acceleration
        q_guess = self._q_guess
        for k in range(count):
            t = k * GRID_S
            if self._joint is not None and t >= self._joint.t_start_s:
                ref = self._joint.sample(t)
            else:
                ref = joint_reference(self.leg, self._foot_plan(t), q_guess)
                q_guess = ref.position  # the next solve starts here: one or two Newton steps
            grid[k] = (ref.position, ref.velocity, ref.acceleration)
        self._grid = frozen(grid)

    def joint_reference(self, t_s: float, foot: TrajectorySample) -> TrajectorySample:
        """The joint reference at ``t_s``: the task's own in joint space, else the planned
        conversion of the foot plan (``plan_joints``; ``foot`` is the foot reference at the
        same time, solved directly when no plan was made)."""
        memo = self._joint_memo
        if memo is not None and memo[0] == t_s:
            return memo[1]
        grid = self._grid
        if self._joint is not None and t_s >= self._joint.t_start_s:
            ref = self._joint.sample(t_s)
        elif grid is not None:
            x = min(max(t_s / GRID_S, 0.0), grid.shape[0] - 1.000001)
            k = int(x)
            row = grid[k] + (x - k) * (grid[k + 1] - grid[k])  # (position, velocity, acc.)
            row.flags.writeable = False
            ref = TrajectorySample(t_s, row[0], row[1], row[2])
        else:
            ref = joint_reference(self.leg, foot, self._q_guess)
            self._q_guess = ref.position
        self._joint_memo = (t_s, ref)
        return ref

    def _forward(self, joint: TrajectorySample) -> TrajectorySample:
        leg, q, qd = self.leg, joint.position, joint.velocity
        jac = leg.jacobian(q)
        acc = jac @ joint.acceleration + leg.jdot_v(q, qd)
        return TrajectorySample(joint.t_s, leg.foot(q), frozen(jac @ qd), frozen(acc))


class TaskScore:
    """Errors of a run, from the readings the controller saw and the plate's measurement."""

    __slots__ = ("_foot", "_force", "_joint", "_joint_t", "_pos", "_push", "task")

    def __init__(self, task: StandTask) -> None:
        self.task = task
        self._foot: list[float] = []
        self._joint: list[FloatArray] = []
        self._joint_t: list[float] = []
        self._force: list[float] = []
        self._push: list[tuple[float, FloatArray]] = []
        self._pos: list[FloatArray] = []

    def add(self, reading: LegReading, plate_normal_n: float) -> None:
        """Score one tick: the reading against the reference at its time."""
        task = self.task
        t = reading.t_s
        ref = task.reference(t)
        foot = task.leg.foot(reading.q)
        if task.name is TaskName.PUSH:
            self._push.append((t, foot))
        if t < task.measure_from_s:
            return
        err = ref.foot.position - foot
        if task.name is TaskName.SCRAPE:
            self._foot.append(abs(float(err[0])))  # tangential only: z is force-controlled
        elif task.name not in (TaskName.PRESS, TaskName.PUSH):
            self._foot.append(float(np.hypot(err[0], err[1])))
        if task.contact:
            self._force.append(plate_normal_n - ref.normal_force_n)
        if task.name in (TaskName.SWING, TaskName.HOLD):
            self._joint.append(task.joint_reference(t, ref.foot).position - reading.q)
            self._joint_t.append(t)
        self._pos.append(reading.q)

    def joint_error_series(self) -> tuple[FloatArray, FloatArray]:
        """(time [s], |q_d - q| [rad]) of the joint tasks, for plots."""
        norm = np.linalg.norm(np.array(self._joint).reshape(-1, 2), axis=1)
        return frozen(self._joint_t), frozen(norm)

    def report(self, stiffness_n_per_m: float | None = None) -> dict[str, Any]:
        """The errors, JSON-ready (keys carry their units)."""
        out: dict[str, Any] = {"samples": len(self._pos)}
        if self._foot:
            e = np.array(self._foot) * 1e3
            out["rms_error_mm"] = float(np.sqrt(np.mean(e**2)))
            out["peak_error_mm"] = float(e.max())
        if self._joint:
            j = np.array(self._joint)
            norm = np.linalg.norm(j, axis=1)
            out["rms_error_rad"] = float(np.sqrt(np.mean(norm**2)))
            out["peak_error_rad"] = float(norm.max())
            tail = j[-max(1, len(j) // 5) :]  # the last fifth: the steady state
            out["final_error_rad"] = [float(x) for x in tail.mean(axis=0)]
        if self._force:
            f = np.array(self._force)
            settled = f[len(f) // 10 :] if self.task.name is TaskName.PRESS else f
            out["rms_force_error_n"] = float(np.sqrt(np.mean(settled**2)))
            out["peak_force_error_n"] = float(np.abs(settled).max())
            out["mean_force_n"] = float(np.mean(settled) + PRESS_N)
            out["peak_force_error_ratio"] = out["peak_force_error_n"] / PRESS_N
        if self._push:
            out.update(self._stiffness(stiffness_n_per_m))
        return out

    def _stiffness(self, prescribed: float | None) -> dict[str, Any]:
        t = np.array([s[0] for s in self._push])
        x = np.array([s[1] for s in self._push])
        before = x[(t > START_S - 0.3) & (t < START_S)].mean(axis=0)
        after = x[t > START_S + PUSH_RAMP_S + 0.3].mean(axis=0)
        moved = after - before
        push = np.array(PUSH_N)
        k = push / np.where(np.abs(moved) > 1e-9, moved, math.nan)
        out: dict[str, Any] = {
            "push_n": list(PUSH_N),
            "displacement_mm": [float(m * 1e3) for m in moved],
            "stiffness_n_per_m": [float(v) for v in k],
        }
        if prescribed is not None:
            out["prescribed_stiffness_n_per_m"] = prescribed
            out["stiffness_error_ratio"] = float(np.max(np.abs(k / prescribed - 1.0)))
        return out
