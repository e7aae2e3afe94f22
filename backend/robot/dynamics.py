"""Rigid-body dynamics of JIMI with pinocchio, built from the generated URDF.

``JimiDynamics.model`` is the immutable description (treat it as read-only); every query takes
a scratch ``data`` from ``create_data()``, so one model serves many threads, each with its own
data. Results are fresh read-only arrays, never views into ``data``.

Equations of motion in the model's generalized coordinates (``Scenario.coordinate_names``):
``M(q) qdd + C(q, v) v + g(q) = S tau + J_foot(q)^T f + tau_passive``, with ``S`` selecting
(hip, knee), ``f`` the world (x, y, z) force on the foot centre, and armature (reflected rotor
inertia) on the hip and knee diagonal of ``M``, as MuJoCo counts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from backend.arrays import frozen as frozen
from backend.robot.description import JimiDescription, jimi_description
from backend.robot.errors import RobotModelError
from backend.robot.scenario import ACTUATED_JOINTS, Scenario
from backend.robot.urdf import robot_urdf

FloatArray = npt.NDArray[np.float64]
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True, slots=True)
class DynamicsTerms:
    """Everything a whole-body controller needs at one state, from one pinocchio pass."""

    mass_matrix: FloatArray
    """M(q), nv x nv, symmetric, armature included."""
    coriolis_v: FloatArray
    """C(q, v) v: Coriolis and centrifugal generalized forces."""
    gravity: FloatArray
    """g(q): generalized gravity forces."""
    world_p_com: FloatArray
    """Centre of mass in world (x, y, z)."""
    centroidal_momentum: FloatArray
    """(linear; angular about the centre of mass), world axes, rigid bodies only."""


class JimiDynamics:
    """pinocchio model of JIMI on one mount, with the queries the controllers use."""

    __slots__ = (
        "_fixed_mass_kg",
        "_foot_id",
        "_layout",
        "_world_p_fixed_com",
        "_zero_v",
        "description",
        "model",
        "scenario",
        "selection",
    )

    def __init__(
        self, description: JimiDescription | None = None, scenario: Scenario | None = None
    ) -> None:
        self.description = jimi_description() if description is None else description
        self.scenario = Scenario() if scenario is None else scenario
        model = pin.buildModelFromXML(robot_urdf(self.description, self.scenario))
        names = tuple(model.names)[1:]
        if names != self.scenario.coordinate_names:
            raise RobotModelError(
                f"URDF joints {names} differ from {self.scenario.coordinate_names}"
            )
        # URDF cannot carry armature; MuJoCo adds it to M's diagonal, so must we.
        for joint in (self.description.hip, self.description.knee):
            model.armature[self._v_index(model, joint.name)] = joint.armature_kgm2
        self.model: Any = model
        # pinocchio merges links fixed to the world (the clamped body on the stand) into the
        # universe and leaves them out of centerOfMass and the centroidal momentum; they are
        # added back so both always cover the whole robot, as MuJoCo's subtree does.
        fixed = model.inertias[0]
        self._fixed_mass_kg = float(fixed.mass)
        self._world_p_fixed_com = frozen(fixed.lever)
        self._foot_id: int = model.getFrameId("foot")
        self._zero_v = frozen(np.zeros(model.nv))
        nn, n = model.nv * model.nv, model.nv
        # Where terms() finds each field in its buffer: n, C v, g, CoM, momentum.
        self._layout = (
            n,
            slice(nn, nn + n),
            slice(nn + n, nn + 2 * n),
            slice(nn + 2 * n, nn + 2 * n + 3),
            slice(nn + 2 * n + 3, nn + 2 * n + 9),
        )
        sel = np.zeros((model.nv, len(ACTUATED_JOINTS)))
        for col, name in enumerate(ACTUATED_JOINTS):
            sel[self._v_index(model, name), col] = 1.0
        self.selection: FloatArray = frozen(sel)
        """S: maps (tau_hip, tau_knee) to generalized forces."""

    @staticmethod
    def _v_index(model: Any, joint_name: str) -> int:
        return int(model.joints[model.getJointId(joint_name)].idx_v)

    @property
    def nv(self) -> int:
        """Number of generalized velocities (= coordinates: every joint is 1-dof)."""
        return int(self.model.nv)

    @property
    def total_mass_kg(self) -> float:
        """Mass of the whole robot (computeTotalMass skips links fixed to the world)."""
        return math.fsum(float(inertia.mass) for inertia in self.model.inertias)

    def create_data(self) -> Any:
        """Fresh scratch space for the queries (one per thread)."""
        return self.model.createData()

    def home(self) -> FloatArray:
        """q of the ``home`` keyframe (same numbers as the MJCF's)."""
        return frozen(self.scenario.home_q(self.description))

    def check_state(
        self, q: npt.ArrayLike, v: npt.ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Validate shapes and finiteness; returns float64 (q, v), v zero when omitted."""
        qa = np.asarray(q, dtype=np.float64)
        va = self._zero_v if v is None else np.asarray(v, dtype=np.float64)
        n = self._layout[0]  # nv: pinocchio's own attribute costs a microsecond per read
        if qa.shape != (n,) or va.shape != (n,):
            raise RobotModelError(
                f"state vectors (q, v, qdd) must have shape ({n},) for "
                f"{self.scenario.coordinate_names}, "
                f"got {qa.shape} and {va.shape}"
            )
        # math.isfinite over lists: a fifth of np.isfinite's cost on 5-vectors (per-step path).
        if not (all(map(math.isfinite, qa.tolist())) and all(map(math.isfinite, va.tolist()))):
            raise RobotModelError("q and v must be finite")
        return qa, va

    def terms(self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike) -> DynamicsTerms:
        """M, C v, g, centre of mass and centroidal momentum in one ``computeAllTerms`` pass.

        The per-step path: one copy of everything into one buffer, fields as views of it and
        a single read-only flag, because each numpy call costs about a microsecond, as much
        as a whole pinocchio pass. pinocchio's Python ``computeAllTerms`` (like ``crba``)
        already copies the upper triangle of M to the lower (the C++ algorithm fills only
        the upper), and M is column-major, so ``ravel("K")`` is a plain copy.
        """
        qa, va = self.check_state(q, v)
        pin.computeAllTerms(self.model, data, qa, va)
        gravity = data.g
        out = np.concatenate(
            (data.M.ravel("K"), data.nle - gravity, gravity, data.com[0], data.hg.vector)
        )
        n, cv_at, g_at, com_at, h_at = self._layout
        if self._fixed_mass_kg:
            self._add_fixed_links(out[com_at], out[h_at], float(data.mass[0]))
        out.flags.writeable = False
        return DynamicsTerms(
            out[: n * n].reshape(n, n), out[cv_at], out[g_at], out[com_at], out[h_at]
        )

    def _add_fixed_links(self, com: FloatArray, h: FloatArray, moving_kg: float) -> None:
        """Turn pinocchio's moving-subtree CoM and momentum into the whole robot's, in place."""
        com_moving = com.copy()
        com *= moving_kg
        com += self._fixed_mass_kg * self._world_p_fixed_com
        com /= moving_kg + self._fixed_mass_kg
        # The static links carry no momentum; only the reference point moves to the new CoM.
        # (np.cross costs tens of microseconds on 3-vectors; written out instead.)
        dx, dy, dz = (com_moving - com).tolist()
        px, py, pz = h[:3].tolist()
        h[3:] += (dy * pz - dz * py, dz * px - dx * pz, dx * py - dy * px)

    def mass_matrix(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """M(q), symmetric, armature included (the binding fills the lower triangle)."""
        qa, _ = self.check_state(q)
        return frozen(pin.crba(self.model, data, qa))

    def bias_forces(self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """C(q, v) v + g(q) (MuJoCo's qfrc_bias)."""
        qa, va = self.check_state(q, v)
        return frozen(pin.nonLinearEffects(self.model, data, qa, va))

    def gravity(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """g(q)."""
        qa, _ = self.check_state(q)
        return frozen(pin.computeGeneralizedGravity(self.model, data, qa))

    def coriolis_v(self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """C(q, v) v = nonLinearEffects - gravity."""
        qa, va = self.check_state(q, v)
        nle = pin.nonLinearEffects(self.model, data, qa, va).copy()
        return frozen(nle - pin.computeGeneralizedGravity(self.model, data, qa))

    def inverse_dynamics(
        self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike, qdd: npt.ArrayLike
    ) -> FloatArray:
        """M qdd + C v + g by RNEA (armature included): the generalized force that gives qdd."""
        qa, va = self.check_state(q, v)
        aa, _ = self.check_state(qdd)
        return frozen(pin.rnea(self.model, data, qa, va, aa))

    def world_M_foot(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """Placement of the foot frame (sphere centre) in world, as a 4x4 homogeneous matrix."""
        qa, _ = self.check_state(q)
        pin.framesForwardKinematics(self.model, data, qa)
        return frozen(data.oMf[self._foot_id].homogeneous)

    def world_p_foot(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """Foot centre in world (x, y, z)."""
        return frozen(self.world_M_foot(data, q)[:3, 3])

    def world_J_foot(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """3 x nv Jacobian of the foot centre's world velocity (x, y, z)."""
        qa, _ = self.check_state(q)
        j = pin.computeFrameJacobian(self.model, data, qa, self._foot_id, _LWA)
        return frozen(j[:3])

    def world_Jdot_v_foot(self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """dJ/dt v of the foot centre: its world (classical) acceleration when qdd = 0."""
        qa, va = self.check_state(q, v)
        pin.forwardKinematics(self.model, data, qa, va, self._zero_v)
        acc = pin.getFrameClassicalAcceleration(self.model, data, self._foot_id, _LWA)
        return frozen(acc.linear)

    def world_p_com(self, data: Any, q: npt.ArrayLike) -> FloatArray:
        """Centre of mass of the whole robot in world (x, y, z)."""
        qa, _ = self.check_state(q)
        com = np.array(pin.centerOfMass(self.model, data, qa))
        if self._fixed_mass_kg:
            self._add_fixed_links(com, np.zeros(6), float(data.mass[0]))
        com.flags.writeable = False
        return com

    def centroidal_momentum(self, data: Any, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """(linear; angular about the centre of mass) momentum in world axes (no rotor spin)."""
        qa, va = self.check_state(q, v)
        h = np.array(pin.computeCentroidalMomentum(self.model, data, qa, va).vector)
        if self._fixed_mass_kg:
            self._add_fixed_links(np.array(data.com[0]), h, float(data.mass[0]))
        h.flags.writeable = False
        return h
