"""The ground reaction force estimated from joint torques through the foot Jacobian.

At rest (or slowly moving) with the foot on the ground, the actuated rows of
``M qdd + C v + g = S tau + J_foot^T f`` reduce to ``g_a(q) = tau + J_a^T f``, where ``J_a`` is
the planar (x, z) foot Jacobian's hip and knee columns. Two equations, two unknowns: the
sagittal force the ground exerts on the foot. Near full extension ``J_a`` is singular and the
solve is a least-squares one (the force along the leg is then unobservable from torques).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from backend.robot.dynamics import JimiDynamics, frozen
from backend.robot.errors import RobotModelError
from backend.robot.scenario import ACTUATED_JOINTS

FloatArray = npt.NDArray[np.float64]
#: Rows of the planar (x, z) components of a world vector.
_XZ = (0, 2)
#: Singular values below this fraction of the largest are dropped (a straight leg).
_RCOND = 1e-6


def static_foot_force(
    dyn: JimiDynamics, data: Any, q: npt.ArrayLike, tau_joint_nm: npt.ArrayLike
) -> FloatArray:
    """World (x, y, z) force of the ground on the foot that balances ``tau_joint_nm``.

    ``tau_joint_nm`` is (tau_hip, tau_knee), the torques the actuators apply to the joints
    (on a HypoSEA, the spring torque); accelerations and velocities are neglected. y is 0.
    """
    tau = np.asarray(tau_joint_nm, dtype=np.float64)
    if tau.shape != (len(ACTUATED_JOINTS),) or not np.all(np.isfinite(tau)):
        raise RobotModelError(
            f"tau_joint_nm must be two finite torques (hip, knee), got {tau_joint_nm!r}"
        )
    cols = [int(np.argmax(dyn.selection[:, k])) for k in range(len(ACTUATED_JOINTS))]
    jac = dyn.world_J_foot(data, q)[np.ix_(_XZ, cols)]
    g_a = dyn.gravity(data, q)[cols]
    f_xz = np.linalg.lstsq(jac.T, g_a - tau, rcond=_RCOND)[0]
    return frozen((f_xz[0], 0.0, f_xz[1]))
