"""The squat jump: from standing, crouch, push as hard as the actuators allow, fly, land.

Same parts as hopping (estimator, stance and flight inverse dynamics, HypoSEA torque map);
the centre of mass follows a quick crouch (a countermovement: 12 cm in 0.18 s, with no pause
at the bottom), then the push asks for more vertical force than the knee can give (the
torque limit clips it, the knee rotor winds its spring at full speed), until the leg is
nearly straight. The quick crouch matters: stopping the fall winds the knee spring, and
the push starts from a loaded spring instead of from a rotor that must first catch up
(0.27 m after a slow 0.8 s crouch and a pause, 0.38 m this way, on the boom). In flight the
foot is held under the centre of mass at the landing length, the knee flexing just before
contact (swing-leg retraction); the landing is a damped stance back to the standing height.

By default the push keeps the joints within the HypoSEA-v2's 10.6 rad/s: it caps the
centre of mass's rise at the speed the upright path allows (``jump_bound``) and takes off
once the rise meets that cap, which only falls as the leg straightens; the flight keeps the
take-off length while the knee spring unloads, then stretches to the landing length.
Uncapped (``speed_limit_rad_s = 0``) the knee reaches 15 rad/s before the foot leaves the
ground and 28.8 rad/s as the shank springs out after it.

The free robot (``JumpParams.hop_in_flight``) holds its body's pitch until the take-off,
keeps the unloading knee spring's force through the centre of mass, and hands over to the
hop controller at the landing's touchdown (``handover_at_touchdown``; or in the flight): the
landing is its first stance, and the jump ends in hopping.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from backend.balance.contact import foot_force_n, joint_torque_nm
from backend.balance.controller import ControlOutput, HopController
from backend.balance.errors import BalanceError
from backend.balance.estimator import EstimatorGains, StateEstimator
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.jump_bound import UprightPath, jump_bound, upright_path
from backend.balance.pitch import (
    flight_weighted_torques,
    in_friction_cone,
    pitch_acc_aim,
    stance_pitch_dynamics,
)
from backend.balance.rules import GRAVITY
from backend.balance.state import JointSample, MocapSample, Phase, RobotState
from backend.balance.torque import SeaTorqueMap
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, HypoSeaParams
from backend.robot.dynamics import JimiDynamics
from backend.robot.errors import RobotModelError
from backend.robot.inverse_dynamics import flight_inverse_dynamics, stance_inverse_dynamics
from backend.robot.scenario import Mount


@dataclass(frozen=True, slots=True)
class JumpParams:
    """Timing and depth of the squat jump."""

    stand_s: float = 0.4
    """Hold the start pose this long."""
    squat_m: float = 0.12
    """How far the centre of mass goes down before the push."""
    squat_s: float = 0.18
    """Duration of the crouch."""
    hold_s: float = 0.02
    """Pause at the bottom (short: the wound spring must not wait)."""
    push_bw: float = 4.0
    """Vertical force asked for in the push, in body weights (more than the knee can give)."""
    max_leg_m: float = 0.655
    """The push ends at this centre-of-mass-to-foot distance."""
    landing_leg_m: float = 0.58
    """Foot held this far below the centre of mass in flight (0.60 m flexed the knee at
    10.6-10.7 rad/s on landing, 0.53 m left too little stroke to stop the fall)."""
    retract_height_m: float = 0.05
    """Speed-capped jump, swing-leg retraction: once the falling foot is this close to the
    ground (the estimate), the knee is asked to flex (``retract_nm``), so that it is already
    turning towards flexion when the landing's extending torque winds its spring; see
    ``_flight_torques`` (0.045-0.055 m with a landing leg of 0.57-0.59 m all landed within
    10.6 rad/s)."""
    retract_nm: float = 3.0
    """Flexing knee torque added for the retraction [Nm] (the rotor is at its speed limit
    either way: 3 and 8 Nm landed alike)."""
    kp: float = 150.0
    """Centre-of-mass height gain while standing, crouching and landing [1/s^2]."""
    kd: float = 25.0
    """Centre-of-mass velocity gain [1/s]."""
    torque_limit_nm: float = 62.0
    speed_limit_rad_s: float = JOINT_SPEED_LIMIT_RAD_S
    """The push keeps every joint within this speed (the HypoSEA-v2's 10.6 rad/s) by capping
    the centre of mass's rise along the upright path (``jump_bound``) and takes off once the
    rise meets the cap; 0 pushes until the leg is straight, whatever the speeds."""
    extend_after_s: float = 0.1
    """Speed-capped jump: the flight keeps the take-off length this long, while the knee
    spring unloads (stretching at once kept the foot on the ground at 11 rad/s)."""
    extend_s: float = 0.3
    """Speed-capped jump: then the flight stretches the leg to ``landing_leg_m`` over this long."""
    speed_margin: float = 0.65
    """The push aims at this share of the speed cap: the force acts through the springs,
    whose stored torque keeps pushing after the rotor backs off. Over motion-capture seeds
    0-3 the knee peaked at 9.6-10.2 rad/s on the ground with 0.65, 10.2-11.05 with 0.7."""
    touchdown_speed_margin: float = 0.63
    """Free robot handed over at the touchdown (``handover_at_touchdown``): the push's share
    of the speed cap instead of ``speed_margin``. Over motion-capture seeds 0-3 the whole
    jump's knee peaked at 10.45-10.60 rad/s with 0.65 (the push, and the shank's spring-out
    after it) and at 10.16-10.23 rad/s with 0.63 (0.62 and 0.64 fell on one seed each);
    docs/balance-controller.md."""
    speed_gain_per_s: float = 300.0
    """Vertical acceleration per m/s of rise beyond the aimed cap [1/s]."""
    hop_in_flight: bool = True
    """Free robot: the hop controller (``HopController``) takes the robot over in the
    flight, once the time left to touchdown is ``handover_before_touchdown_s``, so that its
    flight rules (Raibert's placement and the pitch task) have the descent to place the foot
    and take out the pitch, and its stance absorbs the landing: the jump ends in hopping.
    (Handed over at the landing's touchdown or in its rebound, with the pitch left free in
    the push, the robot fell.) The boom lands on the jump's own landing stage."""
    handover_before_touchdown_s: float = 0.3
    """Free robot: hand over once the ballistic time left to touchdown is at most this (and
    not before the take-off's spring unloading, ``extend_after_s``). 0.2 s gave the knee
    10.1-12.0 rad/s on the landing over motion-capture seeds 0-3, 0.3 s 10.0-11.2."""
    handover_at_touchdown: bool = True
    """Free robot (with ``hop_in_flight``): hand over at the landing's touchdown (the
    ``land`` stage: the foot within 2.5 cm of the ground) into the hop controller's stance,
    after the jump's own flight with its swing-leg retraction, which winds the knee spring
    before contact. With ``flight_pitch_weight`` 0.2, ``stance_pitch_lean_rad`` -0.3 and
    ``touchdown_speed_margin`` 0.63 the whole jump keeps the knee within 10.16-10.23 rad/s on
    motion-capture seeds 0-3; handed over in the flight instead (False) the landing's knee
    reached 11.48-11.55 rad/s. A narrow point: each neighbour tried (a margin of 0.62 or
    0.64, a lean of -0.25 or -0.4 rad) fell on one of the four seeds
    (docs/balance-controller.md)."""
    flight_pitch_weight: float = 0.2
    """Free robot: the weight of a pitch task in the jump's own flight solve (the hop's
    ``flight_pitch_kp``/``kd`` on the hop estimator's pitch rate, against 1 for the foot's x
    and z, ``flight_weighted_torques``); 0: the foot alone."""
    hop_landing_leg_m: float = 0.605
    """Free robot handed over: the hop controller's touchdown length for the landing only
    (its hops touch down at ``GaitParams.touchdown_leg_m``, 0.605 m; 0.58 and 0.59 m fell on
    three and on four of seeds 0-3 with the swing-leg retraction, 0.58 m on three without)."""
    hop_landing_stance_s: float = 0.3
    """Free robot handed over: the hop controller's stance time for the landing only (its
    hops take 0.245 s): the landing stops a fall of about 1.5 m/s, and a longer sinusoid
    asks for a lower peak (the knee's spring reached 64.4-67 Nm with 0.245 s, 60.6-61.8 Nm
    with 0.3 s; 0.35 s fell on three of the four seeds)."""
    stance_pitch_lean_rad: float | None = -0.3
    """Free robot handed over: from standing to the take-off the stance holds the body's
    pitch here (the hop's stance pitch task, ``backend.balance.pitch``) instead of leaving it
    free; None: free. Left free, the squat pitched the body by -0.47 to +0.23 rad by the
    take-off, depending on the motion-capture seed, and seed 3 reached 0.65-0.69 rad at the
    landing; held at 0, -0.2 or -0.4 rad, seeds 0-3 peaked at 0.53-0.56, 0.44-0.47 and
    0.52-0.53 rad (the take-off's momentum turns the body forward in the flight), all with
    the hand-over in the flight; handed over at the touchdown, -0.3 rad."""
    unloading_hip: bool = True
    """Free robot, take-off: while the knee spring unloads against the ground after the push
    (``extend_after_s``), the hip holds the foot force on the line through the centre of
    mass, given the knee's measured spring torque (``_unloading_hip_nm``): that force has no
    moment about the centre of mass, so the unloading adds no angular momentum (0.264 N m s
    at lift-off without it, by the plant)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_limit_rad_s) and self.speed_limit_rad_s >= 0.0):
            raise BalanceError(
                f"jump speed_limit_rad_s must be a finite number >= 0 (0: no cap), "
                f"got {self.speed_limit_rad_s!r}"
            )
        for name in (
            "stand_s",
            "squat_m",
            "squat_s",
            "hold_s",
            "push_bw",
            "kp",
            "kd",
            "extend_after_s",
            "extend_s",
            "speed_gain_per_s",
            "retract_height_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise BalanceError(f"jump {name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.retract_nm) and self.retract_nm >= 0.0):
            raise BalanceError(
                f"jump retract_nm must be a finite number >= 0 (0: no retraction), "
                f"got {self.retract_nm!r}"
            )
        if not (math.isfinite(self.flight_pitch_weight) and 0.0 <= self.flight_pitch_weight <= 1.0):
            raise BalanceError(
                f"jump flight_pitch_weight must lie in [0, 1] (the foot's weight is 1), "
                f"got {self.flight_pitch_weight!r}"
            )
        for name in ("handover_before_touchdown_s", "hop_landing_stance_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 0.5):
                raise BalanceError(f"jump {name} must lie in [0.1, 0.5] s, got {value!r}")
        if not (math.isfinite(self.hop_landing_leg_m) and 0.5 <= self.hop_landing_leg_m < 0.635):
            raise BalanceError(
                f"jump hop_landing_leg_m must lie in [0.5, 0.635) m (below the hop's extension "
                f"guard), got {self.hop_landing_leg_m!r}"
            )
        lean = self.stance_pitch_lean_rad
        if lean is not None and not (math.isfinite(lean) and abs(lean) <= 0.5):
            raise BalanceError(
                f"jump stance_pitch_lean_rad must be None (pitch free) or within 0.5 rad of "
                f"upright, got {lean!r}"
            )
        if not 0.0 < self.squat_m <= 0.2:
            raise BalanceError(f"squat_m must lie in (0, 0.2] m, got {self.squat_m!r}")
        # A share of the speed cap: above 1 the push would aim beyond the joints' limit.
        for name in ("speed_margin", "touchdown_speed_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise BalanceError(
                    f"jump {name} is a share of the speed cap and must lie in (0, 1], got {value!r}"
                )


class JumpController:
    """One squat jump; ``update`` once per telemetry tick, like ``HopController``."""

    def __init__(
        self, dyn: JimiDynamics, sea: HypoSeaParams, params: JumpParams | None = None
    ) -> None:
        if dyn.scenario.mount is Mount.STAND:
            raise BalanceError("jumping needs a floating base: the boom or the free robot")
        self.dyn = dyn
        self.params = params or JumpParams()
        # The jump's stance fixes both GRF components and leaves the body's pitch free. With
        # the momentum-based pitch rate the free robot's squat turned the body by 1.4 rad and
        # it tumbled after take-off; it was tuned on the motion-capture rate alone. (The free
        # robot's pitch task runs on the hop controller's estimator, built below.)
        self.estimator = StateEstimator(dyn, EstimatorGains(momentum_pitch_rate=False))
        self._map = SeaTorqueMap(sea)
        self._data: Any = dyn.create_data()
        self._mass = dyn.total_mass_kg
        self.phase = Phase.STAND
        self.stage = "stand"
        """stand, squat, hold, push, flight, land; or (free robot) hop, once the hop
        controller has taken over."""
        self._t0: float | None = None
        self._z0 = 0.0
        self._x0 = 0.0
        self._t_stage = 0.0
        # One sampling of the path serves the push's cap and the bound.
        path = upright_path(dyn)
        limit = self.params.speed_limit_rad_s
        self._path = path if limit > 0.0 else None
        self.bound = jump_bound(dyn, speed_limit_rad_s=limit or JOINT_SPEED_LIMIT_RAD_S, path=path)
        """The model's bound within the speed limit (the table's 10.6 rad/s when uncapped)."""
        self._flight_leg_m = self.params.landing_leg_m
        self._sea = sea
        self._free = dyn.scenario.mount is Mount.FREE
        # The hop controller's own estimator (the momentum-based pitch rate its rules need)
        # runs beside the jump's from the start, so that it has the take-off's angular
        # momentum when it takes over.
        self._hop_estimator = (
            StateEstimator(dyn) if self._free and self.params.hop_in_flight else None
        )
        # The hop's gait (its pitch gains serve the jump's own pitch tasks too) and the
        # landing's, built once: a GaitParams costs a fifth of a 1 ms tick.
        self._hop_gait = GaitParams(torque_limit_nm=self.params.torque_limit_nm)
        self._hop_ctrl = (
            None
            if self._hop_estimator is None
            else HopController(
                dyn,
                sea=sea,
                command=HopCommand(),
                gait=replace(
                    self._hop_gait,
                    touchdown_leg_m=self.params.hop_landing_leg_m,
                    stance_s=self.params.hop_landing_stance_s,
                ),
                estimator=self._hop_estimator,
            )
        )
        self._landed = False
        """Whether the hop controller has landed (and runs on its own gait)."""
        self.hop: HopController | None = None
        """The hop controller once it has taken over (free robot)."""

    @property
    def hands_over(self) -> bool:
        """Whether this jump hands the robot to the hop controller (the free robot)."""
        return self._hop_estimator is not None

    def _stage(self, name: str, t: float) -> None:
        self.stage = name
        self._t_stage = t
        # (At the hand-over the jump takes the hop controller's phase, ``_hand_over``.)
        self.phase = Phase.FLIGHT if name == "flight" else Phase.STANCE

    def update(
        self, hip: JointSample, knee: JointSample, mocap: Iterable[MocapSample] = ()
    ) -> ControlOutput:
        """One tick: estimate, advance the stage, torques, rotor setpoints."""
        if self.hop is not None:
            out = self._hop_tick(self.hop, hip, knee, mocap)
            self.phase = out.phase
            return out
        frames = list(mocap)  # both estimators read them
        stance = self.stage != "flight"
        est = self.estimator.update(hip, knee, frames, stance=stance)
        hop_est = (
            None
            if self._hop_estimator is None
            else self._hop_estimator.update(hip, knee, frames, stance=stance)
        )
        if est is None:
            counts = (
                self._map.rotor_counts(0.0, hip.link_rad),
                self._map.rotor_counts(0.0, knee.link_rad),
            )
            return ControlOutput(Phase.STAND, (0.0, 0.0), counts, (0.0, 0.0), (0.0, 0.0), None)
        t = est.t_s
        if self._t0 is None:
            self._t0, self._z0, self._x0 = t, est.com_xz[1], est.com_xz[0]
            self._t_stage = t
        self._advance(est, t)
        grf = (0.0, 0.0)
        try:
            if self.phase is Phase.FLIGHT:
                tau = self._flight_torques(est, t - self._t_stage)
                if self._free and self.params.unloading_hip:
                    tau = (self._unloading_hip_nm(est, hip, knee, tau[0]), tau[1])
            else:
                grf = self._stance_force(est, t - self._t_stage)
                if hop_est is not None and self.params.stance_pitch_lean_rad is not None:
                    grf, tau = self._pitch_task_torques(est, hop_est, grf[1])
                else:
                    sol = stance_inverse_dynamics(
                        self.dyn, self._data, est.q, est.v, np.asarray(grf)
                    )
                    tau = (float(sol.tau_nm[0]), float(sol.tau_nm[1]))
        except RobotModelError:
            tau = (0.0, 0.0)
        lim = self.params.torque_limit_nm
        tau = (min(max(tau[0], -lim), lim), min(max(tau[1], -lim), lim))
        if hop_est is not None and self.params.handover_at_touchdown:
            if self.stage == "land":
                self._hand_over(hop_est, t, in_stance=True)
        elif hop_est is not None and self._hand_over_now(est):
            self._hand_over(hop_est, t)  # from the next tick on
        counts = (
            self._map.rotor_counts(tau[0], float(est.q[-2])),
            self._map.rotor_counts(tau[1], float(est.q[-1])),
        )
        return ControlOutput(self.phase, tau, counts, grf, (0.0, 0.0), est)

    def _advance(self, est: RobotState, t: float) -> None:
        p = self.params
        since = t - self._t_stage
        leg = math.hypot(est.com_xz[0] - est.foot_xz[0], est.com_xz[1] - est.foot_xz[1])
        if self.stage == "stand" and since >= p.stand_s:
            self._stage("squat", t)
        elif self.stage == "squat" and since >= p.squat_s:
            self._stage("hold", t)
        elif self.stage == "hold" and since >= p.hold_s:
            self._stage("push", t)
        elif self.stage == "push" and (leg >= p.max_leg_m or since > 0.6 or self._at_takeoff(est)):
            if self._path is not None:
                # Fly with the leg as it is: stretching it to the landing length would spring
                # the shank out far beyond the speed limit.
                self._flight_leg_m = leg
            self._stage("flight", t)
        elif self.stage == "flight" and since > 0.1 and est.foot_xz[1] < 0.025:
            self._stage("land", t)

    def _unloading_hip_nm(
        self, est: RobotState, hip: JointSample, knee: JointSample, flight_hip_nm: float
    ) -> float:
        """The hip torque while the knee spring unloads against the ground after the push.

        A foot force f on the line from the foot to the centre of mass (unit ``u``) has no
        moment about it; statically ``tau = -J^T f`` (``contact.foot_force_n``), so such a
        force needs ``tau_h = tau_k (J_h . u) / (J_k . u)`` with the knee's measured spring
        torque ``tau_k``. The flight's own hip torque once the foot is off (the measured
        force below 5 % of the weight) or after ``extend_after_s``.
        """
        if est.t_s - self._t_stage >= self.params.extend_after_s:
            return flight_hip_nm
        tau_k = joint_torque_nm(knee.deflection_rad, self._sea)
        tau_h = joint_torque_nm(hip.deflection_rad, self._sea)
        _, fz = foot_force_n(self.dyn, self._data, est.q, (tau_h, tau_k))
        if fz < 0.05 * self._mass * GRAVITY:
            return flight_hip_nm
        ux, uz = est.com_xz[0] - est.foot_xz[0], est.com_xz[1] - est.foot_xz[1]
        jac = np.asarray(self.dyn.world_J_foot(self._data, est.q))[[0, 2]]
        along_h = float(jac[0, -2] * ux + jac[1, -2] * uz)
        along_k = float(jac[0, -1] * ux + jac[1, -1] * uz)
        if abs(along_k) < 1e-6:
            return flight_hip_nm  # the knee has no lever along the leg: nothing to balance
        return tau_k * along_h / along_k

    def _hand_over_now(self, est: RobotState) -> bool:
        """In the flight, after the take-off's spring unloading, once the ballistic time left
        to a touchdown at the landing's length is at most ``handover_before_touchdown_s``."""
        p = self.params
        if self.stage != "flight" or est.t_s - self._t_stage < p.extend_after_s:
            return False
        drop = est.com_xz[1] - (self.dyn.description.foot_radius_m + p.hop_landing_leg_m)
        vz = est.com_v_xz[1]
        left = (vz + math.sqrt(max(vz * vz + 2.0 * GRAVITY * drop, 0.0))) / GRAVITY
        return left <= p.handover_before_touchdown_s

    def _pitch_task_torques(
        self, est: RobotState, hop_est: RobotState, vertical_n: float
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """Free robot before the take-off: the vertical force and the body's pitch
        acceleration (the hop's stance pitch task, ``backend.balance.pitch``), the pitch rate
        from the hop estimator's angular momentum; the horizontal force within a friction
        cone (``FRICTION_MU``; the seed's stance solve with it clipped)."""
        g = self._hop_gait
        lean = self.params.stance_pitch_lean_rad or 0.0
        pitch_acc = pitch_acc_aim(
            float(est.q[2]), float(hop_est.v[2]), lean, g.pitch_kp, g.pitch_kd
        )
        _, f, tau = stance_pitch_dynamics(self.dyn, self._data, est.q, est.v, vertical_n, pitch_acc)
        fx = in_friction_cone(float(f[0]), vertical_n)
        if fx == float(f[0]):
            return (fx, vertical_n), (float(tau[0]), float(tau[1]))
        sol = stance_inverse_dynamics(
            self.dyn, self._data, est.q, est.v, np.array([fx, vertical_n])
        )
        return (fx, vertical_n), (float(sol.tau_nm[0]), float(sol.tau_nm[1]))

    def _hop_tick(
        self, hop: HopController, hip: JointSample, knee: JointSample, mocap: Iterable[MocapSample]
    ) -> ControlOutput:
        """The hop controller's tick; once it has landed, its own gait from the next phase."""
        out = hop.update(hip, knee, mocap)
        if hop.touchdowns and not self._landed:
            hop.base_gait = self._hop_gait
            self._landed = True
        return out

    def _hand_over(self, hop_est: RobotState, t: float, in_stance: bool = False) -> None:
        """The hop controller takes over from the next tick, on its own estimator, with the
        landing's gait until it has landed."""
        hop = self._hop_ctrl
        assert hop is not None  # built in __init__ whenever the jump hands over
        if in_stance:
            hop.take_over_in_stance(hop_est)
        else:
            hop.take_over_in_flight(hop_est)
        self.hop = hop
        self._stage("hop", t)
        self.phase = hop.phase

    def _at_takeoff(self, est: RobotState) -> bool:
        """Speed-capped push: the centre of mass rises at the cap, which only falls from here
        on as the leg straightens, so staying down would slow the rise (the bound's take-off
        is where the cap is met, the best apex)."""
        # Only within 0.3 rad of the bound's take-off knee angle: a push ending deeper in the
        # squat would leave the stroke that the bound's march still uses.
        if self._path is None or float(est.q[-1]) > self.bound.takeoff_knee_rad + 0.3:
            return False
        return est.com_v_xz[1] >= self._aimed_rise_mps(self._path, float(est.q[-1]))

    def _aimed_rise_mps(self, path: UprightPath, knee_rad: float) -> float:
        """The rise the speed-capped push aims at: ``speed_margin`` of the path's cap here
        (``touchdown_speed_margin`` when the jump hands over to the hop controller at the
        touchdown)."""
        p = self.params
        at_touchdown = self.hands_over and p.handover_at_touchdown
        margin = p.touchdown_speed_margin if at_touchdown else p.speed_margin
        return margin * path.speed_cap_mps(knee_rad, p.speed_limit_rad_s)

    def _stance_force(self, est: RobotState, since: float) -> tuple[float, float]:
        p, m = self.params, self._mass
        z_ref, vz_ref, az_ref = self._z0, 0.0, 0.0
        if self.stage == "squat":
            s = min(since / p.squat_s, 1.0)
            z_ref = self._z0 - p.squat_m * 0.5 * (1.0 - math.cos(math.pi * s))
            vz_ref = -p.squat_m * 0.5 * math.pi * math.sin(math.pi * s) / p.squat_s
            az_ref = -p.squat_m * 0.5 * math.pi**2 * math.cos(math.pi * s) / p.squat_s**2
        elif self.stage == "hold":
            z_ref = self._z0 - p.squat_m
        if self.stage == "push":
            fz = p.push_bw * m * GRAVITY
            if self._path is not None:
                cap = self._aimed_rise_mps(self._path, float(est.q[-1]))
                over = m * (GRAVITY + p.speed_gain_per_s * (cap - est.com_v_xz[1]))
                fz = min(fz, max(over, 0.0))
        else:
            acc = az_ref + p.kp * (z_ref - est.com_xz[1]) + p.kd * (vz_ref - est.com_v_xz[1])
            fz = max(m * (GRAVITY + acc), 0.0)
        # Keep the centre of mass over the foot and the body where it started.
        ax = 0.5 * p.kp * (self._x0 - est.com_xz[0]) - p.kd * est.com_v_xz[0]
        dz = est.com_xz[1] - est.foot_xz[1]
        fx = (est.com_xz[0] - est.foot_xz[0]) * fz / dz + m * ax if dz > 0.05 else 0.0
        return min(max(fx, -0.5 * fz), 0.5 * fz), fz

    def _flight_torques(self, est: RobotState, since: float) -> tuple[float, float]:
        """The flight's torques, and the swing-leg retraction just before the landing.

        Without the retraction the knee met the ground at rest and flexed at 10.9 rad/s 20 ms
        later: the soft spring (30 Nm/rad at no deflection) took that long to hold the body,
        which meanwhile fell faster. Flexing the knee just before contact and reversing its
        rotor as the foot reaches the ground (the ``land`` stage) winds the spring against
        the shank's own flexing momentum, so the spring already holds a load at contact.
        """
        tau = self._flight(est)
        p = self.params
        # The speed-capped jump only: from the uncapped jump's 0.39 m the retraction's flexed
        # knee left too little stroke and the hip went below 0.3 m.
        falling = self._path is not None and est.com_v_xz[1] < 0.0 and since > p.extend_after_s
        if falling and est.foot_xz[1] < p.retract_height_m:
            tau = (tau[0], tau[1] + p.retract_nm)
        return tau

    def _flight(self, est: RobotState) -> tuple[float, float]:
        p = self.params
        # From the take-off length to the landing length with a (1 - cos) profile: slow
        # enough for the knee, and a landing on a bent leg had no stroke left to stop the fall.
        s = min(max(est.t_s - self._t_stage - p.extend_after_s, 0.0) / p.extend_s, 1.0)
        span = p.landing_leg_m - self._flight_leg_m
        leg = self._flight_leg_m + span * 0.5 * (1.0 - math.cos(math.pi * s))
        dleg = span * 0.5 * math.pi * math.sin(math.pi * s) / p.extend_s
        px, pz = est.com_xz[0], est.com_xz[1] - leg
        ax = 300.0 * (px - est.foot_xz[0]) + 35.0 * (est.com_v_xz[0] - est.foot_v_xz[0])
        vz = est.com_v_xz[1] - dleg
        az = -GRAVITY + 300.0 * (pz - est.foot_xz[1]) + 35.0 * (vz - est.foot_v_xz[1])
        hop_est = self._hop_estimator.state if self._hop_estimator is not None else None
        if hop_est is not None and p.flight_pitch_weight > 0.0:
            g = self._hop_gait
            pitch_acc = pitch_acc_aim(
                float(est.q[2]), float(hop_est.v[2]), 0.0, g.flight_pitch_kp, g.flight_pitch_kd
            )
            w = (1.0, 1.0, p.flight_pitch_weight)
            tau = flight_weighted_torques(
                self.dyn, self._data, est.q, est.v, (ax, az), pitch_acc, w
            )
            return float(tau[0]), float(tau[1])
        sol = flight_inverse_dynamics(self.dyn, self._data, est.q, est.v, np.array([ax, az]))
        return float(sol.tau_nm[0]), float(sol.tau_nm[1])
