"""Touchdown and lift-off from the boards' data: the foot force the springs' torques imply.

A HypoSEA measures its joint torque for free: the spring deflection (two encoders) through
the hypocycloid curve. With the leg's own inertia small next to the body's, the joint
torques balance the ground force through the foot Jacobian, ``S tau + J^T f = 0`` on the
joint rows, so ``f = -(J_joints^T)^-1 tau``. In flight the measured torques are the ones the
swing asks for; the force is therefore taken on the torque *beyond* what was commanded, so
that a fast swing does not read as ground contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.balance.errors import BalanceError
from backend.hyposea import HypoSeaParams, spring_torque
from backend.robot.dynamics import FloatArray, JimiDynamics

_XZ = [0, 2]


def joint_torque_nm(deflection_rad: float, params: HypoSeaParams) -> float:
    """The joint torque a HypoSEA's spring gives at this deflection (its torque sensor)."""
    return spring_torque(
        deflection_rad, params.spring_k_n_per_m, params.spring_r_m, params.pretension_m
    )


def foot_force_n(
    dyn: JimiDynamics, data: Any, q: FloatArray, tau_hip_knee_nm: tuple[float, float]
) -> tuple[float, float]:
    """Ground force on the foot (world x, z) that the joint torques (hip, knee) hold statically."""
    jac = np.asarray(dyn.world_J_foot(data, q))[_XZ]
    joints = jac[:, -2:]  # columns hip, knee: the last two coordinates on every mount
    det = float(joints[0, 0] * joints[1, 1] - joints[0, 1] * joints[1, 0])
    if abs(det) < 1e-6:
        return 0.0, 0.0  # leg stretched: no lever, no information
    th, tk = tau_hip_knee_nm
    # f = -(J_j^T)^-1 tau, with the 2 x 2 inverse written out.
    fx = -(joints[1, 1] * th - joints[1, 0] * tk) / det
    fz = -(-joints[0, 1] * th + joints[0, 0] * tk) / det
    return fx, fz


@dataclass(frozen=True, slots=True)
class ContactThresholds:
    """When the detector switches, in body weights of vertical foot force."""

    touchdown_bw: float = 0.25
    """Flight to stance above this (on the torque beyond the commanded one)."""
    liftoff_bw: float = 0.08
    """Stance to flight below this, once the stance is past ``liftoff_after``."""
    liftoff_after: float = 0.6
    """Fraction of the planned stance before an unloaded foot counts as lift-off."""

    def __post_init__(self) -> None:
        for name in ("touchdown_bw", "liftoff_bw", "liftoff_after"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise BalanceError(f"{name} must be a finite number > 0, got {value!r}")
        if self.liftoff_bw >= self.touchdown_bw:
            raise BalanceError("liftoff_bw must be below touchdown_bw (hysteresis)")
