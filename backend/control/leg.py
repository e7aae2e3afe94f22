"""The leg on the test stand as a 2-link arm: the model terms every controller here uses.

With the body clamped (``Mount.STAND``) the generalized coordinates are exactly (hip, knee),
so M, C v and g are 2 x 2 and 2-vectors, and the foot's task space is its world (x, z): the
rows x and z of the model's own foot Jacobian (y is the fixed leg plane).

The model also carries the joints' viscous friction F(qd) = b qd (the description's
``damping_nms``, the rotor's b_r N^2, which MuJoCo applies as joint damping and pinocchio's
RNEA leaves out): the notes' tau = M qdd + V + G + F.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from backend.arrays import frozen as frozen
from backend.control.errors import ControlError
from backend.control.mat2 import Mat2, Vec2
from backend.robot.description import JimiDescription, Link, jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from drivers.frozen import quick_constructor

FloatArray = npt.NDArray[np.float64]
#: Rows of the world foot position/Jacobian that span the leg plane: x and z.
TASK_ROWS = (0, 2)
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def scaled_description(desc: JimiDescription, factor: float) -> JimiDescription:
    """The same robot with every mass, inertia and armature multiplied by ``factor``.

    Geometry is unchanged: each part keeps its shape, so scaling its mass scales its inertia
    tensor by the same factor. This is how a model error is made: a second ``JimiDynamics``
    is built from the scaled description (M, C and g all scale by ``factor`` exactly).
    """
    if not (math.isfinite(factor) and factor > 0.0):
        raise ControlError(f"model error factor must be a finite number > 0, got {factor!r}")

    def link(lk: Link) -> Link:
        return replace(lk, parts=tuple(replace(p, mass_kg=p.mass_kg * factor) for p in lk.parts))

    return replace(
        desc,
        body=link(desc.body),
        thigh=link(desc.thigh),
        shank=link(desc.shank),
        hip=replace(desc.hip, armature_kgm2=desc.hip.armature_kgm2 * factor),
        knee=replace(desc.knee, armature_kgm2=desc.knee.armature_kgm2 * factor),
    )


@dataclass(frozen=True, slots=True)
class TermFloats:
    """The terms of ``LegTerms`` as float tuples: the laws compute on floats (numpy's call
    overhead on 2 x 2 arrays costs more than the arithmetic), so the tick reads these and
    never converts."""

    mass_matrix: Mat2
    """M(q)."""
    coriolis_v: Vec2
    """C(q, v) v."""
    gravity: Vec2
    """g(q)."""
    friction: Vec2
    """F(qd)."""
    foot: Vec2
    """Foot centre (x, z)."""
    jacobian: Mat2
    """J(q)."""
    jdot_v: Vec2
    """dJ/dt v."""
    foot_velocity: Vec2
    """J v."""


@dataclass(frozen=True, slots=True)
class LegTerms:
    """Model terms of the stand leg at one state (all in (hip, knee) / world (x, z)).

    Held as floats (``floats``, what the control laws read); each array property makes a
    read-only array on access (a microsecond each, which the tick does not spend).
    """

    floats: TermFloats
    """The terms as Python floats."""

    @property
    def mass_matrix(self) -> FloatArray:
        """M(q), 2 x 2."""
        return frozen(self.floats.mass_matrix)

    @property
    def coriolis_v(self) -> FloatArray:
        """C(q, v) v."""
        return frozen(self.floats.coriolis_v)

    @property
    def gravity(self) -> FloatArray:
        """g(q)."""
        return frozen(self.floats.gravity)

    @property
    def friction(self) -> FloatArray:
        """F(qd) = b qd, viscous joint friction."""
        return frozen(self.floats.friction)

    @property
    def foot(self) -> FloatArray:
        """Foot centre (x, z) in world."""
        return frozen(self.floats.foot)

    @property
    def jacobian(self) -> FloatArray:
        """J(q): d(foot x, z)/d(hip, knee), 2 x 2."""
        return frozen(self.floats.jacobian)

    @property
    def jdot_v(self) -> FloatArray:
        """dJ/dt v: the foot's acceleration when qdd = 0."""
        return frozen(self.floats.jdot_v)

    @property
    def foot_velocity(self) -> FloatArray:
        """J v."""
        return frozen(self.floats.foot_velocity)


# The tick builds both every call: plain stores, not object.__setattr__ per field.
_term_floats = quick_constructor(TermFloats)
_leg_terms = quick_constructor(LegTerms)


class StandLeg:
    """A pinocchio model of the leg on the stand, with scratch data of its own (one thread)."""

    __slots__ = ("_damping", "_data", "_foot_id", "_links_m2", "damping", "dynamics")

    def __init__(self, dynamics: JimiDynamics) -> None:
        if dynamics.scenario.mount is not Mount.STAND:
            raise ControlError(
                f"the leg controllers need the body clamped (Mount.STAND), "
                f"got {dynamics.scenario.mount.value!r}"
            )
        self.dynamics = dynamics
        self._data: Any = dynamics.create_data()
        self._foot_id: int = dynamics.model.getFrameId("foot")
        desc = dynamics.description
        self._links_m2 = desc.thigh_length_m * desc.shank_length_m
        self.damping: FloatArray = frozen([desc.hip.damping_nms, desc.knee.damping_nms])
        """b: viscous friction of (hip, knee) [Nm s/rad]."""
        self._damping: tuple[float, float] = (desc.hip.damping_nms, desc.knee.damping_nms)

    @classmethod
    def build(
        cls,
        description: JimiDescription | None = None,
        scenario: Scenario | None = None,
        *,
        model_error: float = 1.0,
    ) -> StandLeg:
        """A leg model, optionally with every mass and inertia off by ``model_error``.

        The model error scales masses, inertias and armature (``scaled_description``), not
        the friction.
        """
        desc = jimi_description() if description is None else description
        if model_error != 1.0:
            desc = scaled_description(desc, model_error)
        return cls(JimiDynamics(desc, Scenario(Mount.STAND) if scenario is None else scenario))

    def mass_matrix(self, q: npt.ArrayLike) -> FloatArray:
        """M(q)."""
        return self.dynamics.mass_matrix(self._data, q)

    def coriolis_v(self, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """C(q, v) v."""
        return self.dynamics.coriolis_v(self._data, q, v)

    def gravity(self, q: npt.ArrayLike) -> FloatArray:
        """g(q)."""
        return self.dynamics.gravity(self._data, q)

    def friction(self, v: npt.ArrayLike) -> FloatArray:
        """F(qd) = b qd."""
        return frozen(self.damping * np.asarray(v, dtype=np.float64))

    def inverse_dynamics(
        self, q: npt.ArrayLike, v: npt.ArrayLike, qdd: npt.ArrayLike
    ) -> FloatArray:
        """M(q) qdd + C(q, v) v + g(q) + F(v): the joint torque that gives qdd."""
        rnea = self.dynamics.inverse_dynamics(self._data, q, v, qdd)
        # On floats: the same sums numpy would do, without its per-call cost on 2-vectors.
        (r0, r1), (v0, v1) = rnea.tolist(), np.asarray(v, dtype=np.float64).tolist()
        b0, b1 = self._damping
        return frozen((r0 + b0 * v0, r1 + b1 * v1))

    def foot(self, q: npt.ArrayLike) -> FloatArray:
        """Foot centre (x, z) in world."""
        return frozen(self.dynamics.world_p_foot(self._data, q)[list(TASK_ROWS)])

    def jacobian(self, q: npt.ArrayLike) -> FloatArray:
        """J(q), 2 x 2: rows x and z of the model's world foot Jacobian."""
        return frozen(self.dynamics.world_J_foot(self._data, q)[list(TASK_ROWS)])

    def jdot_v(self, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """dJ/dt v (x, z)."""
        return frozen(self.dynamics.world_Jdot_v_foot(self._data, q, v)[list(TASK_ROWS)])

    def terms(self, q: npt.ArrayLike, v: npt.ArrayLike) -> LegTerms:
        """Everything at one state, in one pinocchio pass (the control tick's path).

        ``computeAllTerms`` gives M (armature included), C v + g, g, the joint Jacobians and
        the joints' accelerations with qdd = 0, so the foot's classical acceleration read
        after it is dJ/dt v: no second forward pass. The separate queries above would take
        eight passes and eight state checks. The terms are kept as floats (``LegTerms``):
        numpy costs about a microsecond per small array, as much as the pass itself.
        """
        qa, va = self.dynamics.check_state(q, v)
        model, data, foot = self.dynamics.model, self._data, self._foot_id
        pin.computeAllTerms(model, data, qa, va)
        # Python floats from pinocchio's arrays: cheaper than numpy arithmetic on each piece
        # (x and z are rows 0 and 2 of the world quantities). Only the foot's frame is placed.
        (m00, m01), (m10, m11) = data.M.tolist()
        (n0, n1), (g0, g1), (v0, v1) = data.nle.tolist(), data.g.tolist(), va.tolist()
        b0, b1 = self._damping
        x, z = TASK_ROWS
        p = pin.updateFramePlacement(model, data, foot).translation.tolist()
        jac = pin.getFrameJacobian(model, data, foot, _LWA).tolist()
        (j00, j01), (j10, j11) = jac[x], jac[z]
        a = pin.getFrameClassicalAcceleration(model, data, foot, _LWA).linear.tolist()
        floats = _term_floats(
            ((m00, m01), (m10, m11)),
            (n0 - g0, n1 - g1),
            (g0, g1),
            (b0 * v0, b1 * v1),
            (p[x], p[z]),
            ((j00, j01), (j10, j11)),
            (a[x], a[z]),
            (j00 * v0 + j01 * v1, j10 * v0 + j11 * v1),
        )
        return _leg_terms(floats)

    def manipulability(self, q: npt.ArrayLike, jacobian: FloatArray | None = None) -> float:
        """|det J| / (l1 l2) = |sin(knee)|: 1 with the knee at a right angle, 0 leg straight.

        ``jacobian``: J(q) when the caller has it already (saves a pinocchio pass).
        """
        jac = self.jacobian(q) if jacobian is None else jacobian
        (a, b), (c, d) = jac.tolist()
        return self.manipulability_of(((a, b), (c, d)))

    def manipulability_of(self, jacobian: Mat2) -> float:
        """``manipulability`` of a Jacobian given as floats (``LegTerms.floats.jacobian``)."""
        (a, b), (c, d) = jacobian
        return float(abs(a * d - b * c)) / self._links_m2
