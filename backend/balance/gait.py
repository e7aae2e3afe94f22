"""What the operator asks for (speed, hop height) and the gait constants that realise it."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from backend.balance.errors import BalanceError
from backend.balance.rules import GRAVITY

#: Largest forward speed command [m/s] (the design goal is 1.0).
MAX_SPEED_MPS = 1.5
#: Hop heights the controller accepts [m]: the flight must leave time to swing the leg.
HOP_HEIGHT_RANGE_M = (0.02, 0.15)


@dataclass(frozen=True, slots=True)
class HopCommand:
    """The operator's command: forward speed and hop height (apex rise of the centre of mass)."""

    speed_mps: float = 0.0
    """Desired mean forward speed (world +x)."""
    hop_height_m: float = 0.057
    """Rise of the centre of mass from lift-off to apex; 6.8 cm gives a 0.235 s flight."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_mps) and abs(self.speed_mps) <= MAX_SPEED_MPS):
            raise BalanceError(
                f"speed_mps must lie in [-{MAX_SPEED_MPS}, {MAX_SPEED_MPS}], got {self.speed_mps!r}"
            )
        lo, hi = HOP_HEIGHT_RANGE_M
        if not (math.isfinite(self.hop_height_m) and lo <= self.hop_height_m <= hi):
            raise BalanceError(
                f"hop_height_m must lie in [{lo}, {hi}] m, got {self.hop_height_m!r}"
            )

    @property
    def flight_s(self) -> float:
        """Ballistic flight time of the hop height: T_F = sqrt(8 h / g)."""
        return math.sqrt(8.0 * self.hop_height_m / GRAVITY)

    @property
    def liftoff_speed_mps(self) -> float:
        """Vertical CoM speed at lift-off for the hop height: sqrt(2 g h)."""
        return math.sqrt(2.0 * GRAVITY * self.hop_height_m)


@dataclass(frozen=True, slots=True)
class GaitParams:
    """Constants of the three rules and of the swing (lengths in metres, gains in SI)."""

    stance_s: float = 0.245
    """Planned stance time T_S (50 % of a 2.13 Hz stride with the default hop height)."""
    touchdown_leg_m: float = 0.605
    """Distance from the centre of mass to the foot at touchdown. The knee's link speed is
    the leg's rate of length change over d(length)/d(knee), which falls fast as the leg
    straightens: at 0.62 m the knee flexed at touchdown and extended at lift-off beyond the
    HypoSEA-v2's 10.6 rad/s when running (12.2 rad/s at 0.5 m/s); at 0.605 m it stays
    within 10 rad/s, for about 6 Nm more knee torque at the peak (docs/balance-controller.md)."""
    max_leg_m: float = 0.635
    """Guard against full extension in stance: the push ends when the leg is this long (the
    touchdown length plus 3 cm, as it was)."""
    retract_m: float = 0.02
    """How far the swing lifts the foot towards the body at mid-flight."""
    k_speed_s: float = 0.06
    """Raibert's gain: foot placed this many seconds x speed error further ahead."""
    k_speed_i: float = 0.05
    """Free robot, running: the touchdown place moves this many metres further back per
    metre a stride falls short of the commanded speed's distance (speed error x stride time;
    dimensionless: an integral on top of Raibert's proportional term, updated once per
    stride)."""
    placement_bias_max_m: float = 0.1
    """Free robot: the integral's bound (anti-windup)."""
    placement_i_min_joint_speed_rad_s: float = 8.0
    """Free robot: the integral runs only on a motor whose no-load joint speed (the
    controller's belief, V / (K_T N)) reaches this. The panel motor's 5 rad/s hip cannot
    follow a faster stride: with the integral, 6 s at 0.5 m/s took its knee to 15.2 rad/s;
    the table motor (10.76 rad/s) holds 1.0 m/s (docs/balance-controller.md)."""
    swing_done: float = 0.9
    """The swing reaches its touchdown place at this fraction of the expected flight. At
    1 m/s the foot must turn from sweeping back at the running speed to 10 cm ahead; on the
    boom, with 75 % the panel motor's hip lagged and then overshot (11 cm behind, then 5 cm
    beyond the target). 90 % leaves a margin for a flight shorter than planned."""
    running_speed_mps: float = 1.0
    """Free robot on a fast motor (as the speed integral): from rest to this speed the
    touchdown leg, the extension guard, the stance time and the swing's share move linearly
    to their ``running_*`` values, set at each touchdown and lift-off from the ramped speed."""
    running_touchdown_leg_m: float = 0.56
    """``touchdown_leg_m`` at ``running_speed_mps``: a bent knee flexes and extends slower for
    the same rate of leg length (at 1.0 m/s with 0.605 m the knee reached 12.5 rad/s). With
    the hip's cap, 0.56 m rather than 0.57 m took 0.03-0.07 rad/s off the hip's peak for
    0.7 Nm more at the knee (without the cap 0.56 m broke a stride)."""
    running_max_leg_m: float = 0.59
    """``max_leg_m`` at ``running_speed_mps`` (3 cm beyond the touchdown leg, as at rest)."""
    running_stance_s: float = 0.23
    """``stance_s`` at ``running_speed_mps``: a shorter sweep, for a slower thigh at lift-off.
    Before the hip's cap 0.22 s (2.16 hops/s at 1.0 m/s; with 0.23 s 2.11 hops/s, but the hip
    reached 10.84 rad/s in 30 s); with the cap, whose cut shortens the flights, 0.22 s ran at
    2.21 hops/s and 0.23 s at 2.16, the hip's margin 0.71 and 0.55 rad/s on seed 1."""
    running_swing_done: float = 0.97
    """``swing_done`` at ``running_speed_mps``: the swing's peak hip speed falls with the
    time it is given (10 s at 1.0 m/s with a 0.58 m leg: the hip at 11.8 rad/s with 0.9, 11.1
    with 0.97)."""
    running_hip_rate_cap_rad_s: float = 10.0
    """Free robot on a fast motor, running: the stance's vertical force gives way (along the
    leg, keeping the momentum rule's moment) where the hip link's rate would pass this within
    ``hip_rate_horizon_s`` (0: no cap; ``backend.balance.hip_rate``). Uncapped, the hip
    peaked at lift-off at 10.54-10.92 rad/s over 30 s at 1.0 m/s; the rate overshoots the cap
    by up to 0.1 rad/s after lift-off (docs/balance-controller.md)."""
    hip_rate_horizon_s: float = 0.02
    """Running stance: the hip may reach its cap this far ahead, not sooner (0.03 s cut the
    push so early that the flights shortened and the run fell within 9 s)."""
    k_speed_stance: float = 1.5
    """Boom only: the horizontal force removes the speed error with time constant T_S / this."""
    k_speed_stance_far: float = 3.5
    """Boom only: the same for the part of the speed error beyond ``far_speed_error_mps`` (a
    push), added to ``k_speed_stance``. A push just before a touchdown must be braked by that
    stance, the only one with the foot where it can: at 1.0 m/s +10 N s from 8 ms before a
    touchdown is recovered, from 31 ms before it is not (nor with 5 or 7); 2.5 and 5 were
    tried before (docs/balance-controller.md). The unpushed gait never reaches it once the
    touchdown transient is left out (``far_after_touchdown_s``)."""
    far_speed_error_mps: float = 0.3
    """Boom only: speed errors up to this are the steady gait's."""
    far_after_touchdown_s: float = 0.03
    """Boom only: for this long after touchdown the push part is judged on the speed
    estimated just before it. The foot lands moving with the body and the rolling-foot
    estimate dips (at 1.0 m/s from 0.95 to as little as 0.09 m/s in the first 17 ms of every
    stance, the plant's speed unchanged), which gave the push gain 362 ticks of 15 s unpushed."""
    speed_ramp_mps2: float = 0.15
    """A new speed command is approached at this rate (a step of 1 m/s would trip it up)."""
    k_home_per_s: float = 0.5
    """Hopping in place: speed asked for per metre away from the start (at most 0.2 m/s)."""
    swing_kp: float = 400.0
    """Foot position gain in flight [1/s^2]."""
    swing_kd: float = 40.0
    """Foot velocity gain in flight [1/s]."""
    pitch_task: bool = True
    """Free robot: stance fixes the body's pitch acceleration instead of the horizontal GRF."""
    pitch_kp: float = 100.0
    """Free robot: pitch acceleration per radian of pitch error [1/s^2] (or, without the
    pitch task, centroidal torque per radian [Nm/rad])."""
    pitch_kd: float = 20.0
    """Free robot: pitch acceleration per rad/s of pitch rate [1/s] (or centroidal torque per
    unit angular momentum)."""
    flight_pitch_kp: float = 60.0
    """Free robot: flight pitch acceleration per radian of pitch error [1/s^2]."""
    flight_pitch_kd: float = 15.0
    """Free robot: flight pitch acceleration per rad/s of pitch rate [1/s]."""
    flight_weights: tuple[float, float, float] = (1.0, 1.0, 0.1)
    """Free robot: weights of foot x, foot z and pitch acceleration in the flight solve."""
    momentum_blend: tuple[float, float] = (0.5, 1.0)
    """Free robot: share of the centroidal momentum rule in the stance's horizontal force at
    touchdown and at T_S (the rest follows the pitch task)."""
    momentum_k_per_s: float = 20.0
    """Free robot: the momentum rule's tau_c = -k L_c [Nm per N m s]."""
    momentum_plan: bool = True
    """Free robot: the momentum rule aims at the lift-off momentum that turns the body back
    upright over the next flight while the leg swings (zero momentum otherwise)."""
    momentum_bias_gain: float = 0.5
    """Free robot: share of a hop's lift-off momentum miss taken off the next hop's aim."""
    pitch_lean_rad: float = 0.0
    """Desired body pitch (the seed's theta_b0)."""
    knee_ratchet: bool = True
    """Stance: the knee rotor only winds its spring further (no negative rotor work)."""
    stand_s: float = 0.4
    """Time holding the start pose before the first push."""
    torque_limit_nm: float = 62.0
    """Commanded joint torques are clipped here (the HypoSEA-v2 tested 65 Nm)."""
    peak_bounds: tuple[float, float] = (0.6, 1.5)
    """The re-planned peak force stays within these multiples of the formula's."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            values = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in values):
                raise BalanceError(f"gait {f.name} must be finite, got {value!r}")
            if f.name != "pitch_lean_rad" and any(x < 0.0 for x in values):
                raise BalanceError(f"gait {f.name} must be >= 0, got {value!r}")
        if not 0.1 <= self.stance_s <= 0.5:
            raise BalanceError(f"stance_s must lie in [0.1, 0.5] s, got {self.stance_s!r}")
        for prefix in ("", "running_"):
            td, top = getattr(self, prefix + "touchdown_leg_m"), getattr(self, prefix + "max_leg_m")
            if not 0.3 <= td < top <= 0.69:
                raise BalanceError(
                    f"need 0.3 <= {prefix}touchdown_leg_m < {prefix}max_leg_m <= 0.69 m (the "
                    f"leg is 0.67 m), got {td!r} and {top!r}"
                )
        if not 0.1 <= self.running_stance_s <= 0.5:
            raise BalanceError(
                f"running_stance_s must lie in [0.1, 0.5] s, got {self.running_stance_s!r}"
            )
        for name in ("swing_done", "running_swing_done"):
            if not 0.5 <= getattr(self, name) <= 1.0:
                raise BalanceError(f"{name} must lie in [0.5, 1], got {getattr(self, name)!r}")
        if self.running_speed_mps <= 0.0:
            raise BalanceError(f"running_speed_mps must be > 0 m/s, got {self.running_speed_mps!r}")

    def running(self, speed_mps: float) -> GaitParams:
        """This gait with the running schedule applied at ``speed_mps`` (see
        ``running_speed_mps``)."""
        s = min(abs(speed_mps) / self.running_speed_mps, 1.0)

        def lerp(rest: float, run: float) -> float:
            return rest + (run - rest) * s

        return replace(
            self,
            touchdown_leg_m=lerp(self.touchdown_leg_m, self.running_touchdown_leg_m),
            max_leg_m=lerp(self.max_leg_m, self.running_max_leg_m),
            stance_s=lerp(self.stance_s, self.running_stance_s),
            swing_done=lerp(self.swing_done, self.running_swing_done),
        )
