"""The named controllers of ``jimi control``: each law of the library, with its gains and memory,
behind one call ``torque(reading, task, ref) -> (hip, knee) torques``.

Joint-space laws follow the task's joint reference (inverse kinematics of a foot task),
Cartesian laws its foot reference (forward kinematics of a joint task). The force laws need
the plate's force on the foot: they estimate it from the springs' torques
(``sensing.contact_force_estimate``), as the real leg would, and act at the sole's lowest
point. Gains are chosen for the stand through the HypoSEA torque loop (about 12 ms of rotor
lag at the board's default position gain): written once here, with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Protocol

import numpy as np

from backend.control.cartesian import (
    inverse_jacobian_control,
    operational_space,
    operational_space_control,
    resolved_acceleration,
    resolved_rate_control,
    task_gain,
    transpose_jacobian_control,
)
from backend.control.compliance import (
    ConstraintFrame,
    ForceGains,
    ForceState,
    HybridGains,
    Impedance,
    friction_coefficient,
    impedance_control,
    stiffness_control,
)
from backend.control.errors import ControlError
from backend.control.force_tick import ForceTick
from backend.control.joint import (
    PdGains,
    PdVariant,
    PidGains,
    PidState,
    PidTick,
    computed_torque,
    pd_torque,
)
from backend.control.leg import FloatArray, StandLeg, frozen
from backend.control.names import CONTROLLER_INFO, PD_VARIANTS, TaskName, controller_tasks
from backend.control.sensing import MAX_GAP_S, LegReading, contact_force_floats
from backend.control.tasks import Reference, StandTask

#: Joint PD gains of the five study variants and of the PID [Nm/rad, Nm s/rad]: about 15 rad/s
#: on each joint's own inertia, the stiffest the spring's lag leaves well damped.
STUDY_KP: Final = (15.0, 5.0)
STUDY_KV: Final = (1.0, 0.3)
#: Natural frequency of the model-based servos [rad/s] (computed torque, resolved acceleration,
#: operational space, the hybrid's position axis).
SERVO_RAD_S: Final = 30.0
#: Default prescribed foot stiffness of ``stiffness`` and ``impedance`` [N/m]. Across the
#: shank the foot weighs only about 55 g (the knee's inertia over l2^2): at 300 N/m that is
#: 70 rad/s, near what the spring's torque loop follows; 600 N/m already rings and diverges.
STIFFNESS_N_PER_M: Final = 300.0
#: The foot mass the stiffness law's damping is critical for [kg].
STIFFNESS_MASS_KG: Final = 0.3
#: Task-space PD of the transpose-Jacobian scheme [N/m, N s/m]: as stiff as the stiffness law.
TRANSPOSE_KP: Final = STIFFNESS_N_PER_M
TRANSPOSE_KV: Final = 2.0 * math.sqrt(STIFFNESS_N_PER_M * STIFFNESS_MASS_KG)
#: Joint PD of the inverse-Jacobian scheme: 30 rad/s on the hip, 60 rad/s on the light knee.
INVERSE_JACOBIAN_KP: Final = (60.0, 15.0)
INVERSE_JACOBIAN_KV: Final = (2.0, 0.5)
#: Task-space position gain of resolved motion rate control [1/s]: the foot's error decays
#: at this rate through the joint rate servo (the inverse-Jacobian scheme's joint gains).
RATE_GAIN_PER_S: Final = 20.0
#: Force loop: 20 rad/s, critically damped, a slow integral (the spring is the lag to respect).
FORCE_GAINS: Final = ForceGains(kp_per_s2=400.0, ki_per_s3=2000.0, kv_per_s=40.0)
#: The plate's stiffness as first guessed by the force laws (learnt online) [N/m].
PLATE_GUESS_N_PER_M: Final = 2e4


@dataclass(frozen=True, slots=True)
class ControllerOptions:
    """What a user may change about a controller from the command line."""

    model_error: float = 1.0
    """The model-based laws believe every mass and inertia is this factor of the truth."""
    integral_gain: float = 0.0
    """Computed torque: Ki of an integral of the joint error [1/s^3] (0: none)."""
    stiffness_n_per_m: float = STIFFNESS_N_PER_M
    """Prescribed foot stiffness of ``stiffness`` and ``impedance``."""
    plate_friction: float | None = None
    """The plate's Coulomb coefficient the hybrid law feeds forward (None: the model's
    ``foot_friction``)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.model_error) and self.model_error > 0.0):
            raise ControlError(f"model_error must be a number > 0, got {self.model_error!r}")
        if not (math.isfinite(self.integral_gain) and self.integral_gain >= 0.0):
            raise ControlError(f"integral_gain must be >= 0, got {self.integral_gain!r}")
        if not (math.isfinite(self.stiffness_n_per_m) and self.stiffness_n_per_m > 0.0):
            raise ControlError(f"stiffness must be > 0 N/m, got {self.stiffness_n_per_m!r}")
        if self.plate_friction is not None:
            friction_coefficient(self.plate_friction, "plate_friction")


class LegController(Protocol):
    """A control law with its gains and memory (``joint_space``: it follows the joint
    reference, so the task plans one)."""

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """(hip, knee) joint torques for this tick [Nm]."""
        ...


class PdStudy:
    """One of the five PD variants of the direct-drive-arm study on the joint reference."""

    joint_space = True

    def __init__(self, variant: PdVariant, model: StandLeg) -> None:
        self.variant, self.model = variant, model
        self.gains = PdGains.make(STUDY_KP, STUDY_KV)

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The variant's law."""
        joint = task.joint_reference(reading.t_s, ref.foot)
        return pd_torque(self.variant, self.gains, self.model, joint, reading.q, reading.v)


class Pid:
    """Independent-joint PID (no model at all), with anti-windup at 30 Nm."""

    joint_space = True

    def __init__(self) -> None:
        self._tick = PidTick(PidGains.make(STUDY_KP, (120.0, 36.0), STUDY_KV, 30.0))
        """``pid_step`` on floats (tested against it bit for bit)."""

    @property
    def gains(self) -> PidGains:
        """The gains the law runs with."""
        return self._tick.gains

    @gains.setter
    def gains(self, gains: PidGains) -> None:
        # The tick reads its gains once, so new gains need a new tick; the integral stays.
        if not isinstance(gains, PidGains):
            raise ControlError(f"pid gains must be PidGains, got {type(gains).__name__}")
        self._tick = PidTick(gains, self._tick.state)

    @property
    def state(self) -> PidState:
        """The integrator's memory."""
        return self._tick.state

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """u = Kp e + Ki int e + Kd e_dot."""
        joint = task.joint_reference(reading.t_s, ref.foot)
        (p0, p1), (w0, w1) = joint.position.tolist(), joint.velocity.tolist()
        (q0, q1), (v0, v1) = reading.q.tolist(), reading.v.tolist()
        return frozen(self._tick.step(p0 - q0, p1 - q1, w0 - v0, w1 - v1, reading.dt_s))


class ComputedTorque:
    """Computed torque on the joint reference, with an optional integral of the error.

    With the integral the servo is qdd_d + Kv e' + Kp e + Ki int e: the model error's
    steady-state error (eq. 10.25 at rest) is integrated away.
    """

    joint_space = True

    def __init__(self, model: StandLeg, integral_gain: float) -> None:
        self.model = model
        self.gains = PdGains.critically_damped(SERVO_RAD_S)
        self.ki = integral_gain
        self.integral = np.zeros(2)

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """tau = M(q) (qdd_d + Kv e' + Kp e + Ki int e) + C qd + g + F."""
        joint = task.joint_reference(reading.t_s, ref.foot)
        if self.ki:
            self.integral = self.integral + (joint.position - reading.q) * reading.dt_s
            # The integral enters as an extra acceleration: fold it into the reference's.
            joint = type(joint)(
                joint.t_s,
                joint.position,
                joint.velocity,
                frozen(joint.acceleration + self.ki * self.integral),
            )
        return computed_torque(self.gains, self.model, joint, reading.q, reading.v)


class Cartesian:
    """A Cartesian law of the foot reference (resolved acceleration, inverse or transpose
    Jacobian, operational space)."""

    def __init__(self, law: str, model: StandLeg) -> None:
        self.law, self.model = law, model
        w = SERVO_RAD_S
        self.kp, self.kv = task_gain("kp", w * w), task_gain("kv", 2.0 * w)
        self.transpose_kp = task_gain("kp", TRANSPOSE_KP)
        self.transpose_kv = task_gain("kv", TRANSPOSE_KV)
        self.joint = PdGains.make(INVERSE_JACOBIAN_KP, INVERSE_JACOBIAN_KV)

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The chosen law."""
        m, q, v, foot = self.model, reading.q, reading.v, ref.foot
        if self.law == "resolved_acceleration":
            return resolved_acceleration(m, self.kp, self.kv, foot, q, v)
        if self.law == "operational_space":
            return operational_space_control(m, self.kp, self.kv, foot, q, v)
        if self.law == "inverse_jacobian":
            return inverse_jacobian_control(m, self.joint, foot, q, v)
        return transpose_jacobian_control(m, self.transpose_kp, self.transpose_kv, foot, q, v)


class ResolvedRate:
    """Resolved motion rate control: the foot velocity wanted, xd_d + K (x_d - x), resolved
    to joint rates by the (damped) inverse Jacobian, which a joint rate servo follows."""

    def __init__(self, model: StandLeg) -> None:
        self.model = model
        self.gain = task_gain("gain", RATE_GAIN_PER_S)
        self.joint = PdGains.make(INVERSE_JACOBIAN_KP, INVERSE_JACOBIAN_KV)
        self.q_command: FloatArray | None = None
        """The integral of the rate commands (starts at the first reading)."""
        self.near_singular_ticks = 0
        """Ticks on which the damped inverse was used."""

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The rate servo's torque; the rate command integrates into the joint command."""
        # After a gap the integral restarts where the leg is: integrating K (x_d - x) over
        # the whole gap (K dt > 1) would overshoot the error and step the servo's torque.
        gap = reading.dt_s > MAX_GAP_S
        q_cmd = reading.q if self.q_command is None or gap else self.q_command
        tau, rate = resolved_rate_control(
            self.model, self.gain, self.joint, ref.foot, reading.q, reading.v, q_cmd
        )
        (c0, c1), (r0, r1) = q_cmd.tolist(), rate.joint_velocity.tolist()
        dt = min(reading.dt_s, MAX_GAP_S)
        self.q_command = frozen((c0 + r0 * dt, c1 + r1 * dt))  # on floats, as numpy would
        self.near_singular_ticks += int(rate.near_singular)
        return tau


class Stiffness:
    """Active stiffness about the foot reference: tau = -J^T (K dx + D xd) + g."""

    def __init__(self, model: StandLeg, stiffness: float) -> None:
        self.model = model
        self.k = task_gain("stiffness", stiffness)
        self.d = task_gain("damping", 2.0 * math.sqrt(stiffness * STIFFNESS_MASS_KG))

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The spring law."""
        return stiffness_control(
            self.model, self.k, self.d, ref.foot.position, reading.q, reading.v
        )


class ImpedanceLaw:
    """Impedance control on the estimated contact force: the prescribed stiffness, the foot's
    own operational-space mass at the start (so that free motion needs no force feedback,
    which the estimate's lag would destabilize) and critical damping."""

    def __init__(self, model: StandLeg, stiffness: float) -> None:
        self.model, self.k = model, stiffness
        self.impedance: Impedance | None = None
        self.offset = (0.0, -float(model.dynamics.description.foot_radius_m))

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The impedance law."""
        if self.impedance is None:
            mass = operational_space(self.model, reading.q, np.zeros(2)).mass_matrix
            w, vec = np.linalg.eigh(mass)
            root = vec @ np.diag(np.sqrt(w)) @ vec.T  # M_d^(1/2): B_d = 2 sqrt(K) M_d^(1/2)
            self.impedance = Impedance.make(mass, 2.0 * math.sqrt(self.k) * root, self.k)
        m, q, v = self.model, reading.q, reading.v
        terms = m.terms(q, v)  # one pinocchio pass for the estimate and the law
        f = contact_force_floats(m, reading, self.offset, terms)
        return impedance_control(m, self.impedance, ref.foot, f, q, v, terms)


class ForceLaw:
    """Explicit force control (``force``, both axes) or hybrid position/force (``hybrid``:
    x position, z force) of the foot on the plate, on the estimated contact force.

    The hybrid law feeds the plate's friction forward along x from a Coulomb model
    (``compliance.coulomb_force``, coefficient ``friction``) rather than cancelling the
    measured tangential force, which makes a foot starting from rest stick and jump; the knee
    then keeps the normal force while the hip's spring lags that friction's torque
    (``compliance.spring_lag_compensation``)."""

    def __init__(self, model: StandLeg, hybrid: bool, friction: float | None = None) -> None:
        self.model, self.hybrid = model, hybrid
        self.friction = model.dynamics.description.foot_friction if friction is None else friction
        self.offset = (0.0, -float(model.dynamics.description.foot_radius_m))
        w = SERVO_RAD_S
        self.gains = HybridGains(frozen([w * w, 0.0]), frozen([2.0 * w, 0.0]), FORCE_GAINS)
        """x position servo at ``SERVO_RAD_S`` (used by ``hybrid``) and the force loop."""
        self.frame = ConstraintFrame.make(0.0, (hybrid, False))
        """World-aligned: x position-controlled for ``hybrid``, both axes force for ``force``."""
        # The laws above fused on floats for the stand's fixed frame (checked against
        # ``explicit_force_control`` and ``hybrid_control`` in the tests).
        self._tick = ForceTick(
            model, self.gains, self.frame, ForceState.start(PLATE_GUESS_N_PER_M), self.offset,
            friction=self.friction,
        )  # fmt: skip

    @property
    def state(self) -> ForceState:
        """The force loop's memory (integral and stiffness estimates)."""
        return self._tick.state

    def torque(self, reading: LegReading, task: StandTask, ref: Reference) -> FloatArray:
        """The force (or hybrid) law."""
        return self._tick.torque(reading, ref)


Factory = Callable[[StandLeg, ControllerOptions], LegController]
_PD_LAWS: Final = dict(zip(PD_VARIANTS, PdVariant, strict=True))


def _pd(variant: PdVariant) -> Factory:
    return lambda model, options: PdStudy(variant, model)


def _cartesian(law: str) -> Factory:
    return lambda model, options: Cartesian(law, model)


_FACTORIES: Final[dict[str, Factory]] = {
    **{name: _pd(variant) for name, variant in _PD_LAWS.items()},
    "pid": lambda m, o: Pid(),
    "computed_torque": lambda m, o: ComputedTorque(m, o.integral_gain),
    "resolved_rate": lambda m, o: ResolvedRate(m),
    "resolved_acceleration": _cartesian("resolved_acceleration"),
    "operational_space": _cartesian("operational_space"),
    "inverse_jacobian": _cartesian("inverse_jacobian"),
    "transpose_jacobian": _cartesian("transpose_jacobian"),
    "stiffness": lambda m, o: Stiffness(m, o.stiffness_n_per_m),
    "impedance": lambda m, o: ImpedanceLaw(m, o.stiffness_n_per_m),
    "force": lambda m, o: ForceLaw(m, hybrid=False),
    "hybrid": lambda m, o: ForceLaw(m, hybrid=True, friction=o.plate_friction),
}
if set(_FACTORIES) != set(CONTROLLER_INFO):  # one list of names, checked at import
    raise ControlError(f"controller laws {sorted(_FACTORIES)} != names {sorted(CONTROLLER_INFO)}")
#: Every controller: name -> (what it is, the tasks it runs, factory of the model and options).
CONTROLLERS: Final[Mapping[str, tuple[str, frozenset[TaskName], Factory]]] = MappingProxyType(
    {name: (*CONTROLLER_INFO[name], _FACTORIES[name]) for name in CONTROLLER_INFO}
)


def make_controller(
    name: str, task: TaskName, model: StandLeg, options: ControllerOptions
) -> LegController:
    """Controller ``name`` for ``task``; ControlError names what is known or allowed."""
    if name not in CONTROLLERS:
        raise ControlError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}")
    allowed = controller_tasks(name)
    if task not in allowed:
        raise ControlError(
            f"controller {name!r} does not run task {task.value!r}; its tasks: "
            f"{sorted(t.value for t in allowed)}"
        )
    return CONTROLLERS[name][2](model, options)
