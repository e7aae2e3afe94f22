"""The stand's force and hybrid laws fused into one tick on Python floats.

``compliance.explicit_force_control`` and ``compliance.hybrid_control`` are the laws as the
notes state them: any constraint frame, any selection, inputs checked on every call. On the
stand both run in a world-aligned frame with fixed axes (``force``: both force axes;
``hybrid``: x position, z force), and their inputs come from the tick itself (a reading
built from integer counts, the task's own reference), so what can be checked once is checked
here at construction; the tick checks only its reading's ``dt_s`` (a frame interval, which
the integral multiplies) and is otherwise straight-line float arithmetic: no rotations, no
numpy, no records per call. ``tests/test_control_force_tick.py`` replays a tick sequence
through both and holds them equal to 1e-9.
"""

from __future__ import annotations

import math
from typing import Final

from backend.control import mat2
from backend.control.cartesian import operational_terms
from backend.control.compliance import (
    ConstraintFrame,
    ForceState,
    HybridGains,
    StiffnessEstimate,
    contact_force_map,
    contact_jacobian2,
    contact_offset,
    coulomb_force,
    friction_coefficient,
    spring_lag_compensation_a,
)
from backend.control.errors import ControlError
from backend.control.leg import FloatArray, StandLeg, frozen
from backend.control.mat2 import Vec2
from backend.control.sensing import LegReading, contact_force_from
from backend.control.tasks import Reference

#: The frames the fused tick runs, world-aligned: position axes (x, z) -> whether it is the
#: hybrid law (x position, z force) or explicit force control (both force).
_SUPPORTED_AXES: Final = {(True, False): True, (False, False): False}


class ForceTick:
    """Explicit force control of the whole foot force, or hybrid x position / z force with
    the plate's friction fed forward and the knee's share of the hip spring's lag, on floats.

    ``frame`` is the stand's fixed world frame (``aligned``) with position axes
    (False, False): S = 0, both axes force-controlled (``explicit_force_control``); or
    (True, False): S = diag(1, 0), the x position gains of ``gains`` (its ``kp_per_s2[0]``,
    ``kv_per_s[0]``), the Coulomb coefficient ``friction`` fed forward and
    ``spring_lag_compensation`` on the result (what ``controllers.ForceLaw`` does with the
    library's functions). The force loop's gains are ``gains.force`` in both.
    """

    __slots__ = (
        "_estimates",
        "_friction",
        "_gains",
        "_hybrid",
        "_integral",
        "_kp",
        "_kv",
        "_lim",
        "_offset",
        "model",
    )

    def __init__(
        self,
        model: StandLeg,
        gains: HybridGains,
        frame: ConstraintFrame,
        state: ForceState,
        contact_offset_m: Vec2,
        *,
        friction: float = 0.0,
    ) -> None:
        if not frame.aligned or frame.position_axes not in _SUPPORTED_AXES:
            raise ControlError(
                "the fused force tick runs the stand's fixed world frame only: angle 0 with "
                f"position axes (x, z) {' or '.join(map(str, _SUPPORTED_AXES))}; got "
                f"aligned={frame.aligned}, position axes {frame.position_axes}"
            )
        hybrid = _SUPPORTED_AXES[frame.position_axes]
        kp, kv = gains.kp_per_s2.tolist(), gains.kv_per_s.tolist()
        if len(kp) != 2 or len(kv) != 2:
            raise ControlError(f"position gains must be 2 per axis (x, z), got {kp!r}, {kv!r}")
        kp_x, kv_x = float(kp[0]), float(kv[0])
        if hybrid and not all(map(math.isfinite, (kp_x, kv_x))):
            raise ControlError(f"position gains along x must be finite, got {kp_x!r}, {kv_x!r}")
        offset = contact_offset(contact_offset_m)  # ControlError: what an offset must be
        mu = friction_coefficient(friction)
        if len(state.estimates) != 2:
            raise ControlError(f"ForceState needs 2 estimates (x, z), got {len(state.estimates)}")
        integral = state.integral_ns.tolist()
        if len(integral) != 2:
            raise ControlError(f"ForceState needs 2 integrals (x, z), got {len(integral)}")
        force = gains.force
        self.model = model
        self._hybrid = hybrid
        self._gains = (force.kp_per_s2, force.ki_per_s3, force.kv_per_s)
        self._lim = force.integral_limit_ns
        self._kp, self._kv = (kp_x, kv_x) if hybrid else (0.0, 0.0)
        self._friction = mu
        self._offset: Vec2 = offset
        i0, i1 = integral
        self._integral = (i0, i1)
        e0, e1 = state.estimates
        self._estimates: tuple[StiffnessEstimate, StiffnessEstimate] = (e0, e1)

    @property
    def state(self) -> ForceState:
        """The force loop's memory, as ``compliance.ForceState`` (made on access)."""
        return ForceState(frozen(self._integral), self._estimates)

    def torque(self, reading: LegReading, ref: Reference) -> FloatArray:
        """(hip, knee) torques of this tick; the loop's memory moves on.

        ControlError, before any state changes, unless ``reading.dt_s`` is a finite number
        > 0: the integral multiplies by it (a NaN would poison it for good, a negative one
        would wind it backwards).
        """
        dt = reading.dt_s
        if not (math.isfinite(dt) and dt > 0.0):
            raise ControlError(f"dt_s must be a finite number > 0, got {dt!r}")
        m = self.model
        terms = m.terms(reading.q, reading.v)  # one pinocchio pass for everything below
        tf = terms.floats
        s0, s1 = reading.spring_torque_nm.tolist()
        jac = tf.jacobian
        jac_c = contact_jacobian2(jac, self._offset)
        a_c = contact_force_map(jac_c)  # J_c^-T, shared by the estimate and the lag's share
        # The plate's force on the foot from the springs (as ``sensing.contact_force_floats``).
        fx, fz = contact_force_from(a_c, tf, (s0, s1))
        m_x, v_x, g_x, _ = operational_terms(m, reading.q, terms)
        (x0, x1), (u0, u1) = tf.foot, tf.foot_velocity
        kp_f, ki_f, kv_f = self._gains
        lim = self._lim
        i0, i1 = (min(max(i, -lim), lim) for i in self._integral)
        e0, e1 = self._estimates
        normal_n = ref.normal_force_n
        # The z axis is force-controlled in both laws (the hybrid's S' = diag(0, 1)).
        err1 = normal_n - fz
        i1 = min(max(i1 + err1 * dt, -lim), lim)
        e1 = e1.update(fz, x1)
        m11 = m_x[1][1]
        push1 = normal_n + (m11 / e1.stiffness_n_per_m) * (kp_f * err1 + ki_f * i1)
        f_axis1 = -push1 - m11 * kv_f * u1
        if self._hybrid:
            foot = ref.foot
            p_ref, v_ref = foot.position.tolist(), foot.velocity.tolist()
            a_ref = foot.acceleration.tolist()
            acc0 = a_ref[0] + self._kv * (v_ref[0] - u0) + self._kp * (p_ref[0] - x0)
            # The friction model fed forward where it acts (from the desired normal force).
            cancel0 = -coulomb_force(self._friction, max(normal_n, 0.0), v_ref[0])
            (ma0, ma1), f_axis0 = mat2.apply(m_x, (acc0, 0.0)), 0.0
        else:
            err0 = -fx  # no tangential force wanted
            i0 = min(max(i0 + err0 * dt, -lim), lim)
            e0 = e0.update(fx, x0)
            m00 = m_x[0][0]
            push0 = (m00 / e0.stiffness_n_per_m) * (kp_f * err0 + ki_f * i0)
            f_axis0 = -push0 - m00 * kv_f * u0
            ma0 = ma1 = cancel0 = 0.0
        self._integral, self._estimates = (i0, i1), (e0, e1)
        force = (ma0 + f_axis0 + v_x[0] + g_x[0], ma1 + f_axis1 + v_x[1] + g_x[1])
        h, k = mat2.apply_t(jac, force)
        if not self._hybrid:
            return frozen((h, k))
        if cancel0:
            tc0, tc1 = mat2.apply_t(jac_c, (cancel0, 0.0))
            h, k = h + tc0, k + tc1
        # The knee keeps the normal force while the hip's spring lags the friction's torque
        # (``compliance.spring_lag_compensation``, on the same contact Jacobian).
        return frozen(spring_lag_compensation_a((h, k), (s0, s1), a_c))
