"""The hopping controller: estimator, contact detector and the three rules on the stance and
flight inverse dynamics, ending in rotor setpoints for the two HypoSEA boards.

One ``update`` per tick of the boards' telemetry. Phases: STAND (hold the start pose), then
STANCE and FLIGHT in turn; FALLEN when the estimate leaves the range the rules handle.

- STANCE (clocked, T_S): vertical force ``F sin(pi t / T_S)``; the peak is re-planned every
  tick for the first 60 % of the stance so that the stance ends with the lift-off speed the
  hop height asks for (``rules.sinusoid_peak_for_impulse``); in the steady state this is the
  seed's F_peak = pi m g (T_S + T_F) / (2 T_S). The horizontal force follows the centroidal
  angular momentum rule (free robot) or points through the centre of mass with a speed
  correction (boom, whose body cannot pitch). Torques from the stance inverse dynamics.
- FLIGHT: the foot follows a swing from its lift-off place, lifted by ``retract_m``, to its
  touchdown place ahead of the centre of mass (Raibert's placement), parametrised by the
  seed's sigma; torques from the flight inverse dynamics with a PD on the foot.
- Torque to rotor: the HypoSEA torque loop (``backend.control.sea.rotor_setpoint``).
- Free robot running on a fast motor: once the estimate shows a push, the pushed-run rule
  (``backend.balance.push``) changes the flight's weights and the next stance's momentum share
  until the stride after it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.balance.contact import ContactThresholds, foot_force_n, joint_torque_nm
from backend.balance.errors import BalanceError
from backend.balance.estimator import StateEstimator
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.hip_rate import (
    HIP,
    hip_acc_bounds,
    stance_grf_for_hip_rate,
)
from backend.balance.pitch import (
    flight_weighted_torques,
    in_friction_cone,
    pitch_acc_aim,
    stance_pitch_dynamics,
)
from backend.balance.push import PushRule, pushed_in_flight, pushed_in_stance
from backend.balance.rules import (
    GRAVITY,
    centroidal_torque_nm,
    horizontal_grf_n,
    peak_grf_n,
    sinusoid_peak_for_impulse,
    swing_phase,
    touchdown_foot_offset_m,
)
from backend.balance.state import JointSample, MocapSample, Phase, RobotState
from backend.balance.torque import SeaTorqueMap
from backend.control.sea import RAD_PER_COUNT
from backend.hyposea import HypoSeaParams, rotor_joint_speed_rad_s
from backend.robot.dynamics import JimiDynamics
from backend.robot.errors import RobotModelError
from backend.robot.inverse_dynamics import flight_inverse_dynamics, stance_inverse_dynamics
from backend.robot.scenario import Mount

#: The estimate counts as fallen below this CoM height or beyond this pitch.
FALLEN_COM_Z_M = 0.3
FALLEN_PITCH_RAD = 0.7
#: Replan the stance peak up to this fraction of T_S (later the sinusoid's tail is too short).
_REPLAN_UNTIL = 0.6
#: Largest hop-to-hop correction of the lift-off momentum [N m s].
_MAX_MOMENTUM_BIAS = 0.2


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """What one tick decided."""

    phase: Phase
    tau_hip_knee_nm: tuple[float, float]
    """Desired joint torques (hip, knee)."""
    rotor_counts_hip_knee: tuple[int, int]
    """Rotor position setpoints for the boards [1e-5 rad]."""
    grf_desired_n: tuple[float, float]
    """Stance: the desired ground force (x, z); flight: zeros."""
    foot_force_n: tuple[float, float]
    """The foot force the measured spring torques imply (x, z)."""
    state: RobotState | None
    foot_target_xz: tuple[float, float] | None = None
    """Flight: where the swing wants the foot now (world x, z)."""
    speed_error_far_mps: float = 0.0
    """Boom stance: the part of the speed error the push gain ``k_speed_stance_far`` acted on
    this tick (zero while the error is the steady gait's)."""
    pushed: bool = False
    """Free robot running: the pushed-run rule acts this tick (``backend.balance.push``)."""


class HopController:
    """Everything between decoded board samples and rotor setpoints (one robot, one thread)."""

    def __init__(
        self,
        dyn: JimiDynamics,
        sea: HypoSeaParams | None = None,
        command: HopCommand | None = None,
        gait: GaitParams | None = None,
        thresholds: ContactThresholds | None = None,
        estimator: StateEstimator | None = None,
        push_rule: PushRule | None = None,
    ) -> None:
        if dyn.scenario.mount is Mount.STAND:
            raise BalanceError("hopping needs a floating base: the boom or the free robot")
        self.dyn = dyn
        self.sea = sea or HypoSeaParams()
        self.command = command or HopCommand()
        self.base_gait = gait or GaitParams()
        """The gait as given (at rest)."""
        self.gait = self.base_gait
        """The gait in effect: the base, or on a fast motor its running schedule at the
        ramped speed (``GaitParams.running``), set at each touchdown and lift-off."""
        self.thresholds = thresholds or ContactThresholds()
        self.estimator = estimator or StateEstimator(dyn)
        self._data: Any = dyn.create_data()
        self._torque_map = SeaTorqueMap(self.sea)
        self._free = dyn.scenario.mount is Mount.FREE
        self._mass = dyn.total_mass_kg
        self.phase = Phase.STAND
        self._t0: float | None = None
        self._x0: float | None = None
        self._t_phase = 0.0
        self._peak_n = 0.0
        self._liftoff_rel = (0.0, -self.gait.touchdown_leg_m)
        self._liftoff_rel_v = (0.0, 0.0)
        self._last_tau = (0.0, 0.0)
        self._foot_target: tuple[float, float] | None = None
        self._ratchet: int | None = None
        self._speed_ref = 0.0
        self._t_speed = 0.0
        self._momentum_aim: float | None = None
        self._momentum_bias = 0.0
        self._speed_far = 0.0
        self._vx_touchdown = 0.0
        self._placement_bias = 0.0
        self._bias_sign = 0.0
        """The command's direction the placement bias was learnt in."""
        self._fast_motor = rotor_joint_speed_rad_s(self.sea) >= (
            self.base_gait.placement_i_min_joint_speed_rad_s
        )
        self._last_liftoff: tuple[float, float] | None = None
        self.push_rule = push_rule or PushRule()
        self._pushed = False
        self._liftoff_vx_l = (0.0, 0.0)
        """Horizontal CoM speed and angular momentum at the last lift-off (both constant in
        an unpushed flight)."""
        self.pushes: list[float] = []
        """When the pushed-run rule began (board clock), once per push noticed."""
        self.pitch_acc_pred = 0.0
        """The body's pitch acceleration the last solve predicts (the estimator's input)."""
        self.touchdowns: list[float] = []
        """Estimated touchdown times (board clock)."""
        self.liftoffs: list[float] = []
        """Estimated lift-off times (board clock)."""

    def take_over_in_flight(self, est: RobotState) -> None:
        """Start in flight from ``est`` (the squat jump hands the robot over in the air): the
        swing runs from the foot's place now, and the start is where the robot is now. Not a
        lift-off: no stride starts here (``liftoffs`` and the placement integral skip it)."""
        self._t0 = self._t_speed = est.t_s
        self._x0 = est.com_xz[0]
        self._enter_flight(est, est.t_s, liftoff=False)

    def take_over_in_stance(self, est: RobotState) -> None:
        """Start in stance from ``est`` (the foot just came down): the stance's clock starts now."""
        self._t0 = self._t_speed = est.t_s
        self._x0 = est.com_xz[0]
        self._enter_stance(est, est.t_s)

    def set_command(self, command: HopCommand) -> None:
        """Change speed or hop height; acts from the next stance or swing."""
        self.command = command

    @property
    def formula_peak_n(self) -> float:
        """The seed's F_peak for the commanded hop at the planned stance time."""
        return peak_grf_n(self._mass, self.gait.stance_s, self.command.flight_s)

    # ------------------------------------------------------------------------ the tick
    def update(
        self, hip: JointSample, knee: JointSample, mocap: Iterable[MocapSample] = ()
    ) -> ControlOutput:
        """One tick: estimate, switch phase, compute torques and rotor setpoints."""
        est = self.estimator.update(
            hip,
            knee,
            mocap,
            stance=self.phase is not Phase.FLIGHT,
            pitch_acc=self.pitch_acc_pred,
        )
        tau_meas = (
            joint_torque_nm(hip.deflection_rad, self.sea),
            joint_torque_nm(knee.deflection_rad, self.sea),
        )
        if est is None:  # no body pose yet: hold the measured torques
            return self._output(
                tau_meas, (hip.link_rad, knee.link_rad), (0.0, 0.0), (0.0, 0.0), None
            )
        t = est.t_s
        if self._t0 is None:
            self._t0 = self._t_speed = t
            self._x0 = est.com_xz[0]
        force = foot_force_n(self.dyn, self._data, est.q, tau_meas)
        self._check_fallen(est)
        self._switch(est, t, tau_meas)
        if not self._pushed and self._fast_running:
            self._watch_push(est, t)
        grf = (0.0, 0.0)
        try:
            if self.phase is Phase.STAND:
                grf = (0.0, self._mass * GRAVITY)
                grf, tau = self._stance_torques(est, grf)
            elif self.phase is Phase.STANCE:
                grf = self._stance_force(est, t - self._t_phase)
                grf, tau = self._stance_torques(est, grf)
            elif self.phase is Phase.FLIGHT:
                tau = self._flight_torques(est, t - self._t_phase)
            else:
                tau = (0.0, 0.0)
        except RobotModelError:
            # Singular leg (fully stretched): no torque this tick rather than a wild one.
            tau = (0.0, 0.0)
        lim = self.gait.torque_limit_nm
        tau = (min(max(tau[0], -lim), lim), min(max(tau[1], -lim), lim))
        self._last_tau = tau
        links = (float(est.q[-2]), float(est.q[-1]))
        return self._output(tau, links, grf, force, est, knee.rotor_rad)

    def _output(
        self,
        tau: tuple[float, float],
        links: tuple[float, float],
        grf: tuple[float, float],
        force: tuple[float, float],
        est: RobotState | None,
        knee_rotor_rad: float | None = None,
    ) -> ControlOutput:
        hip = self._torque_map.rotor_counts(tau[0], links[0])
        knee = self._torque_map.rotor_counts(tau[1], links[1])
        compressing = est is not None and est.com_v_xz[1] < 0.0
        if self.phase is Phase.STANCE and self.gait.knee_ratchet and compressing:
            # While the leg compresses, the knee rotor only winds its spring further (towards
            # more extending torque): the compression loads the spring, the rotor does no
            # negative work, and what the spring stores comes back in the extension, where
            # the rotor follows the sinusoid again.
            if self._ratchet is None and knee_rotor_rad is not None:
                self._ratchet = round(knee_rotor_rad / RAD_PER_COUNT)
            if self._ratchet is not None:
                knee = self._ratchet = min(self._ratchet, knee)
        else:
            self._ratchet = None
        target, self._foot_target = self._foot_target, None
        far, self._speed_far = self._speed_far, 0.0
        return ControlOutput(
            self.phase, tau, (hip, knee), grf, force, est, target, far, self._pushed
        )

    # --------------------------------------------------------------------- phase logic
    def _check_fallen(self, est: RobotState) -> None:
        pitch = float(est.q[2]) if self._free else 0.0
        if est.com_xz[1] < FALLEN_COM_Z_M or abs(pitch) > FALLEN_PITCH_RAD:
            self.phase = Phase.FALLEN

    def _switch(self, est: RobotState, t: float, tau_meas: tuple[float, float]) -> None:
        g, th = self.gait, self.thresholds
        weight = self._mass * GRAVITY
        since = t - self._t_phase
        if self.phase is Phase.STAND:
            assert self._t0 is not None
            if t - self._t0 >= g.stand_s:
                self._enter_stance(est, t)
        elif self.phase is Phase.STANCE:
            leg = math.hypot(est.com_xz[0] - est.foot_xz[0], est.com_xz[1] - est.foot_xz[1])
            # The extension guard acts in the push only: a leg that touches down long is fine.
            if since >= g.stance_s or (leg >= g.max_leg_m and since > 0.3 * g.stance_s):
                self._enter_flight(est, t)
            elif since >= th.liftoff_after * g.stance_s:
                _, fz = foot_force_n(self.dyn, self._data, est.q, tau_meas)
                if fz < th.liftoff_bw * weight:
                    self._enter_flight(est, t)
        elif self.phase is Phase.FLIGHT:
            if since < 0.5 * self.command.flight_s:
                return
            extra = (tau_meas[0] - self._last_tau[0], tau_meas[1] - self._last_tau[1])
            _, fz = foot_force_n(self.dyn, self._data, est.q, extra)
            # The force alone misreads a fast swing, the fused foot height alone lags the
            # latest motion-capture frame by a few mm: a load near the ground, or the ground.
            height = est.foot_xz[1] - self.dyn.description.foot_radius_m
            if (fz > th.touchdown_bw * weight and height < 0.02) or height < 0.004:
                self._enter_stance(est, t)

    def _schedule(self) -> None:
        """Set the gait in effect for the phase that begins (see ``gait``)."""
        self.gait = (
            self.base_gait.running(self._speed_ref) if self._fast_running else self.base_gait
        )

    def _enter_stance(self, est: RobotState, t: float) -> None:
        self._schedule()
        self.phase = Phase.STANCE
        self._t_phase = t
        self._peak_n = self.formula_peak_n
        self._vx_touchdown = est.com_v_xz[0]
        self.touchdowns.append(t)

    def _enter_flight(self, est: RobotState, t: float, liftoff: bool = True) -> None:
        self.phase = Phase.FLIGHT
        self._t_phase = t
        self._liftoff_rel = (
            est.foot_xz[0] - est.com_xz[0],
            est.foot_xz[1] - est.com_xz[1],
        )
        self._liftoff_rel_v = (
            est.foot_v_xz[0] - est.com_v_xz[0],
            est.foot_v_xz[1] - est.com_v_xz[1],
        )
        self._liftoff_vx_l = (est.com_v_xz[0], est.angular_momentum_nms)
        was = self._pushed
        self._pushed = False
        learn = False
        if liftoff:
            self.liftoffs.append(t)
            # A pushed stride (the stance after a pushed flight, or one that lifts off at a
            # speed only a push gives) is not the gait's error: neither the placement integral
            # nor the momentum bias learns from it.
            if self._fast_running and pushed_in_stance(
                self.push_rule, est.com_v_xz[0], self._speed_ref
            ):
                self._begin_push(t)
            learn = not (was or self._pushed)
            self._integrate_placement(est, t, learn)
        self._schedule()
        if not learn:
            self._momentum_aim = None
        if self._free and self._momentum_aim is not None:
            # Hop to hop: the unloading at the end of the stance (where the spring's torque
            # lags the sinusoid's tail) adds momentum the rule cannot see coming; aim that
            # much lower next time.
            miss = est.angular_momentum_nms - self._momentum_aim
            bias = self._momentum_bias + self.gait.momentum_bias_gain * miss
            self._momentum_bias = min(max(bias, -_MAX_MOMENTUM_BIAS), _MAX_MOMENTUM_BIAS)
            self._momentum_aim = None

    @property
    def _fast_running(self) -> bool:
        """Whether the speed integral and the running schedule act: the free robot, running,
        on a motor fast enough to follow (``GaitParams.placement_i_min_joint_speed_rad_s``)."""
        running = self.command.speed_mps != 0.0 or self._speed_ref != 0.0
        return self._free and self._fast_motor and running

    def _watch_push(self, est: RobotState, t: float) -> None:
        """Begin the pushed-run rule where the estimate shows a push (``backend.balance.push``)."""
        rule = self.push_rule
        if self.phase is Phase.FLIGHT:
            now = (est.com_v_xz[0], est.angular_momentum_nms)
            if pushed_in_flight(rule, self._liftoff_vx_l, now):
                self._begin_push(t)
        elif self.phase is Phase.STANCE:
            # The rolling-foot estimate dips after touchdown (to 0.1 m/s at 1.0 m/s in the
            # first 20-30 ms) and the stance brakes and re-accelerates: a speed too high is
            # judged after the dip, one too low from mid-stance on.
            since = (t - self._t_phase) / self.gait.stance_s
            error = est.com_v_xz[0] - self._speed_ref
            fast = since >= rule.stance_fast_after and error > rule.speed_error_mps
            slow = since >= rule.stance_slow_after and error < -rule.speed_error_mps
            if fast or slow:
                self._begin_push(t)

    def _begin_push(self, t: float) -> None:
        if not self._pushed:
            self.pushes.append(t)
        self._pushed = True

    def _integrate_placement(self, est: RobotState, t: float, learn: bool = True) -> None:
        """Free robot, running: once per stride, the stride's mean speed error (lift-off to
        lift-off, on the fused estimate) moves the touchdown place. Raibert's proportional
        term alone leaves the stance's own braking uncorrected (0.5 m/s strides at 1.0 m/s).
        ``learn`` False (a pushed stride): the stride starts the next one, nothing else."""
        g = self.gait
        last, self._last_liftoff = self._last_liftoff, (t, est.com_xz[0])
        if not learn:
            return
        if not self._fast_running:
            self._placement_bias = 0.0
            return
        sign = math.copysign(1.0, self.command.speed_mps) if self.command.speed_mps else 0.0
        if sign != self._bias_sign:
            # A bias learnt running one way would brake the other way for metres.
            self._placement_bias, self._bias_sign = 0.0, sign
        if last is None or not 0.2 < t - last[0] < 1.0:
            return  # no stride to judge (the first lift-off, or a stumble)
        dt = t - last[0]
        error = (est.com_xz[0] - last[1]) / dt - self._speed_ref
        bias = self._placement_bias + g.k_speed_i * error * dt
        lim = g.placement_bias_max_m
        self._placement_bias = min(max(bias, -lim), lim)

    def _speed_target(self, est: RobotState) -> float:
        """The commanded speed, reached at ``speed_ramp_mps2`` (also when the command goes
        to or from zero); hopping in place also pulls back towards the start, or towards
        where a run was brought to a stop."""
        cmd = self.command
        # The ramp's clock runs on every tick, so a command given after hopping in place
        # ramps from then, not from the last time the ramp ran.
        step = self.gait.speed_ramp_mps2 * max(est.t_s - self._t_speed, 0.0)
        self._t_speed = est.t_s
        if cmd.speed_mps != 0.0 or self._speed_ref != 0.0 or self._x0 is None:
            ref = self._speed_ref
            self._speed_ref = ref + min(max(cmd.speed_mps - ref, -step), step)
            if self._speed_ref == 0.0 and cmd.speed_mps == 0.0:
                self._x0 = est.com_xz[0]  # stopped from a run: hop in place here
            return self._speed_ref
        pull = self.gait.k_home_per_s * (self._x0 - est.com_xz[0])
        return min(max(pull, -0.2), 0.2)

    # ------------------------------------------------------------------------ stance
    def _stance_force(self, est: RobotState, t_s: float) -> tuple[float, float]:
        g, m = self.gait, self._mass
        ts = g.stance_s
        formula = self.formula_peak_n
        if t_s < _REPLAN_UNTIL * ts:
            impulse = m * (self.command.liftoff_speed_mps - est.com_v_xz[1]) + m * GRAVITY * (
                ts - t_s
            )
            peak = sinusoid_peak_for_impulse(impulse, t_s, ts)
            lo, hi = g.peak_bounds
            self._peak_n = min(max(peak, lo * formula), hi * formula)
        fz = self._peak_n * math.sin(math.pi * min(t_s / ts, 1.0))
        if self._free:
            pitch_err = float(est.q[2]) - g.pitch_lean_rad
            tau_c = centroidal_torque_nm(
                pitch_err, est.angular_momentum_nms, g.pitch_kp, g.pitch_kd
            )
        else:
            # The boom takes any moment: use the horizontal force to correct the speed, harder
            # for the part of the error only a push makes.
            target = self._speed_target(est)
            dv = target - est.com_v_xz[0]
            # In the touchdown transient the estimate dips (see far_after_touchdown_s): the
            # push part there is judged on the speed estimated just before touchdown.
            dv_far = target - self._vx_touchdown if t_s < g.far_after_touchdown_s else dv
            far = dv_far - min(max(dv_far, -g.far_speed_error_mps), g.far_speed_error_mps)
            self._speed_far = far
            extra = (g.k_speed_stance * dv + g.k_speed_stance_far * far) * m / ts
            tau_c = -extra * (est.com_xz[1] - est.foot_xz[1])
        try:
            fx = horizontal_grf_n(fz, tau_c, est.com_xz, est.foot_xz)
        except BalanceError:
            fx = 0.0
        fx = in_friction_cone(fx, fz)
        return fx, fz

    def _stance_torques(
        self, est: RobotState, grf: tuple[float, float]
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """(grf, torques): the seed's stance inverse dynamics on the boom; on the free robot
        the vertical force and the body's pitch acceleration (``backend.balance.pitch``)."""
        if self._free and self.gait.pitch_task:
            g = self.gait
            pitch_acc = pitch_acc_aim(
                float(est.q[2]), float(est.v[2]), g.pitch_lean_rad, g.pitch_kp, g.pitch_kd
            )
            fz_asked = grf[1]
            qdd, f, tau = stance_pitch_dynamics(
                self.dyn, self._data, est.q, est.v, grf[1], pitch_acc
            )
            self.pitch_acc_pred = float(qdd[2])
            fx_pitch = float(f[0])
            beta = self._momentum_share(est)
            if beta > 0.0:
                # The seed's centroidal rule drives the whole robot's angular momentum to
                # zero; what is left at lift-off turns the body in flight (it is conserved).
                target = self._liftoff_momentum(est) if g.momentum_plan else 0.0
                self._momentum_aim = target
                target -= self._momentum_bias
                tau_c = -g.momentum_k_per_s * (est.angular_momentum_nms - target)
                try:
                    fx_l = horizontal_grf_n(grf[1], tau_c, est.com_xz, est.foot_xz)
                except BalanceError:
                    fx_l = fx_pitch
                fx_pitch = (1.0 - beta) * fx_pitch + beta * fx_l
            fx = in_friction_cone(fx_pitch, grf[1])
            cap = g.running_hip_rate_cap_rad_s
            solved = None  # the stance solve at (fx, grf[1]), where the hip's cap made one
            # A pushed stance needs its vertical force as tau_c's lever: the cut took it to
            # zero within 15 ms there (docs/balance-controller.md).
            if self._fast_running and not self._pushed and cap > 0.0:
                # Running: the hip's rate peaks at lift-off, where the knee's extension turns
                # the thigh back while the body pitches back; the push along the leg gives
                # way before the rate passes the cap (backend.balance.hip_rate).
                _, hi = hip_acc_bounds(float(est.v[HIP]), cap, g.hip_rate_horizon_s)
                lever = (est.com_xz[0] - est.foot_xz[0], est.com_xz[1] - est.foot_xz[1])
                (fx, fz), solved = stance_grf_for_hip_rate(
                    self.dyn, self._data, est.q, est.v, (fx, grf[1]), lever, hi
                )
                fx = in_friction_cone(fx, fz)  # unchanged where the cap left the force
                grf = (fx, fz)
            if fx != float(f[0]) or grf[1] != fz_asked:
                # A blended, clipped or capped force: the seed's stance solve.
                sol = solved or stance_inverse_dynamics(
                    self.dyn, self._data, est.q, est.v, np.array([fx, grf[1]])
                )
                self.pitch_acc_pred = float(sol.qdd[2])
                return (fx, grf[1]), (float(sol.tau_nm[0]), float(sol.tau_nm[1]))
            return (fx, grf[1]), (float(tau[0]), float(tau[1]))
        sol = stance_inverse_dynamics(self.dyn, self._data, est.q, est.v, np.asarray(grf))
        self.pitch_acc_pred = float(sol.qdd[2]) if self._free else 0.0
        return grf, (float(sol.tau_nm[0]), float(sol.tau_nm[1]))

    def _liftoff_momentum(self, est: RobotState) -> float:
        """The angular momentum to lift off with, so that the next flight turns the body back
        to upright while the leg swings to its touchdown place.

        In flight L_c is conserved and affine in the rates, L = I theta_b' + A_h q_h' (+ the
        knee's share, small in a swing that keeps the leg's length); over the flight
        L T_F = I d(theta_b) + A_h d(q_h), with the thigh's world angle theta_b + q_h turning
        by d(phi) = -(x_TD - x_LO) / l as the foot moves from its lift-off place x_LO to its
        touchdown place x_TD relative to the centre of mass.
        """
        g = self.gait
        q = est.q
        unit = np.zeros(self.dyn.nv)
        unit[2] = 1.0
        inertia = float(self.dyn.centroidal_momentum(self._data, q, unit)[4])
        unit[2], unit[3] = 0.0, 1.0
        a_hip = float(self.dyn.centroidal_momentum(self._data, q, unit)[4])
        left = max(g.stance_s - (est.t_s - self._t_phase), 0.0)
        vx = est.com_v_xz[0]
        x_lo = est.foot_xz[0] - est.com_xz[0] - vx * left
        x_td = self._touchdown_offset(vx, est)
        d_phi = -(x_td - x_lo) / g.touchdown_leg_m
        d_pitch = g.pitch_lean_rad - float(q[2])
        return (inertia * d_pitch + a_hip * (d_phi - d_pitch)) / self.command.flight_s

    def _momentum_share(self, est: RobotState) -> float:
        """Share of the momentum rule in the stance's horizontal force, linear in time from
        ``momentum_blend[0]`` at touchdown to ``momentum_blend[1]`` at T_S."""
        if self._pushed:
            return 1.0  # what a push left must go through tau_c, from touchdown on
        b0, b1 = self.gait.momentum_blend
        s = min(max((est.t_s - self._t_phase) / self.gait.stance_s, 0.0), 1.0)
        return min(max(b0 + (b1 - b0) * s, 0.0), 1.0)

    # ------------------------------------------------------------------------ flight
    def _touchdown_offset(self, speed_mps: float, est: RobotState) -> float:
        """Where the foot lands ahead of the centre of mass: Raibert's rule at ``speed_mps``,
        within 0.25 m."""
        g = self.gait
        offset = touchdown_foot_offset_m(
            speed_mps, self._speed_target(est), g.stance_s, g.k_speed_s
        )
        offset += self._placement_bias
        return min(max(offset, -0.25), 0.25)

    def _swing_target(
        self, est: RobotState, t_f: float
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """Desired foot position and velocity relative to the centre of mass."""
        g, cmd = self.gait, self.command
        flight = cmd.flight_s
        x1 = self._touchdown_offset(est.com_v_xz[0], est)
        z1 = -math.sqrt(g.touchdown_leg_m**2 - x1 * x1)
        x0, z0 = self._liftoff_rel
        # sigma runs from pi/2 (lift-off) to 3 pi/2 (touchdown); s = (sigma - pi/2) / pi.
        span = flight * g.swing_done
        sigma = swing_phase(t_f, span)
        s = min((sigma - 0.5 * math.pi) / math.pi, 1.0)
        ds = 1.0 / span if s < 1.0 else 0.0
        # Cubic Hermite from the lift-off place *and velocity* to the touchdown place at
        # rest: a reference that starts where the foot is going asks for no torque spike at
        # lift-off (a spike the free robot's light body would turn with).
        vx0, vz0 = self._liftoff_rel_v
        h00, h10, h01 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2
        d00, d10, d01 = (
            (6 * s**2 - 6 * s) * ds,
            (3 * s**2 - 4 * s + 1) * ds,
            (6 * s - 6 * s**2) * ds,
        )
        lift = g.retract_m * math.sin(math.pi * s)
        dlift = g.retract_m * math.pi * math.cos(math.pi * s) * ds
        x = h00 * x0 + h10 * span * vx0 + h01 * x1
        z = h00 * z0 + h10 * span * vz0 + h01 * z1 + lift
        vx = d00 * x0 + d10 * span * vx0 + d01 * x1
        vz = d00 * z0 + d10 * span * vz0 + d01 * z1 + dlift
        return (x, z), (vx, vz)

    def _flight_torques(self, est: RobotState, t_f: float) -> tuple[float, float]:
        g = self.gait
        (rx, rz), (rvx, rvz) = self._swing_target(est, t_f)
        px, pz = est.com_xz[0] + rx, est.com_xz[1] + rz
        self._foot_target = (px, pz)
        vx, vz = est.com_v_xz[0] + rvx, est.com_v_xz[1] + rvz
        ax = g.swing_kp * (px - est.foot_xz[0]) + g.swing_kd * (vx - est.foot_v_xz[0])
        az = -GRAVITY + g.swing_kp * (pz - est.foot_xz[1]) + g.swing_kd * (vz - est.foot_v_xz[1])
        if self._free and g.pitch_task:
            pitch_acc = pitch_acc_aim(
                float(est.q[2]),
                float(est.v[2]),
                g.pitch_lean_rad,
                g.flight_pitch_kp,
                g.flight_pitch_kd,
            )
            weights, hip_range = g.flight_weights, None
            if self._pushed:
                # The push's momentum turns the body unless the leg takes it: the pitch task
                # above the placement, within the hip's rate.
                rule = self.push_rule
                weights = rule.flight_weights
                hip_range = hip_acc_bounds(
                    float(est.v[HIP]), rule.hip_rate_cap_rad_s, rule.hip_rate_horizon_s
                )
            tau = flight_weighted_torques(
                self.dyn, self._data, est.q, est.v, (ax, az), pitch_acc, weights, hip_range
            )
            return float(tau[0]), float(tau[1])
        sol = flight_inverse_dynamics(self.dyn, self._data, est.q, est.v, np.array([ax, az]))
        return float(sol.tau_nm[0]), float(sol.tau_nm[1])
