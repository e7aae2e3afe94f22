"""Body pose from a late, irregular motion-capture stream fused with the boards' joint data.

The boards give the joint angles (link encoders) every millisecond with no delay worth
counting; motion capture gives the body's pose about every 5 ms, each frame late by a few
to tens of milliseconds. The estimator runs at the boards' rate:

- joints: angles as measured, velocities from timestamped differences through a low-pass;
- base (hip axis x, z and pitch): predicted every tick; in stance from the foot rolling on
  the ground (the foot is a ball: its centre moves at r w_shank along the ground, which
  ``J_foot v`` must equal; taking it as pinned read the base 0.15 m/s slow at 0.3 m/s, as
  the shank turns at 6-10 rad/s after touchdown), in flight from the ballistic centre of
  mass (its velocity changes by g dt only);
- each motion-capture frame is compared with the estimate *at its capture time* (kept in a
  short history) and the error is added to the present estimate and to the history after
  that time, with fixed alpha-beta gains. Late and out-of-order frames are thus fused by
  timestamp; frames older than the history are dropped and counted, frames stamped ahead of
  the joint data wait (a bounded queue) until the joint data catch up.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.balance.errors import BalanceError
from backend.balance.rules import GRAVITY
from backend.balance.state import JointSample, MocapSample, RobotState
from backend.robot.dynamics import JimiDynamics, frozen
from backend.robot.scenario import Mount

#: Rows of the 3-D quantities in the sagittal plane (world x and z).
_XZ = [0, 2]
#: Frames from ahead of the joint data kept waiting at most (0.25 s at 200 Hz).
_MAX_WAITING = 50


@dataclass(frozen=True, slots=True)
class EstimatorGains:
    """Filter constants of the state estimator."""

    position_gain: float = 0.25
    """Fraction of a motion-capture position error corrected per frame (alpha)."""
    velocity_gain_per_s: float = 6.0
    """Flight: CoM velocity correction per metre of position error per frame [1/s] (beta / T)."""
    pitch_rate_gain_per_s: float = 6.0
    """Pitch rate correction per radian of pitch error per frame [1/s]."""
    stance_velocity_blend: float = 0.2
    """Stance: fraction of the gap to the pinned-foot velocity closed per tick (a foot still
    sliding or bouncing at touchdown must not throw the estimate)."""
    joint_velocity_hz: float = 80.0
    """Cut-off of the low-pass on the joint velocities."""
    history_s: float = 0.2
    """How far back a motion-capture frame may be fused."""
    future_tolerance_s: float = 0.003
    """A frame stamped up to this much after the newest joint data is taken as of now."""
    momentum_pitch_rate: bool = True
    """Free robot: predict the pitch rate from the robot's angular momentum (conserved about
    the centre of mass in flight, changed only by gravity's moment about the pinned foot in
    stance) instead of integrating the controller's predicted pitch acceleration, which
    assumes the torques it asked for were delivered."""

    def __post_init__(self) -> None:
        if not 0.0 < self.stance_velocity_blend <= 1.0:
            raise BalanceError(
                f"stance_velocity_blend must lie in (0, 1], got {self.stance_velocity_blend!r}"
            )
        if not 0.0 < self.position_gain <= 1.0:
            raise BalanceError(f"position_gain must lie in (0, 1], got {self.position_gain!r}")
        for name in ("velocity_gain_per_s", "pitch_rate_gain_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise BalanceError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("joint_velocity_hz", "history_s", "future_tolerance_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise BalanceError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class EstimatorCounters:
    """How the motion-capture stream was used."""

    fused: int
    """Frames fused."""
    too_old: int
    """Frames older than the history (dropped)."""
    from_future: int
    """Frames that waited for the joint data to catch up and were dropped unused."""
    latency_s_max: float
    """Largest capture-to-fusion delay seen."""


class StateEstimator:
    """Fuses joint samples and motion-capture frames into a ``RobotState`` (boom or free)."""

    def __init__(self, dyn: JimiDynamics, gains: EstimatorGains | None = None) -> None:
        if dyn.scenario.mount is Mount.STAND:
            raise BalanceError("the state estimator needs a floating base (boom or free)")
        self.dyn = dyn
        self.gains = gains or EstimatorGains()
        self._data: Any = dyn.create_data()
        self._free = dyn.scenario.mount is Mount.FREE
        self._mass = dyn.total_mass_kg
        self._nb = 3 if self._free else 2
        self._foot_r = dyn.description.foot_radius_m
        self._started = False
        self._t = 0.0
        self._base = [0.0, 0.0, 0.0]  # x, z, pitch
        self._com_v = [0.0, 0.0]
        self._pitch_rate = 0.0
        self._joints = [0.0, 0.0]  # hip, knee
        self._joint_v = [0.0, 0.0]
        # History of (t, x, z, pitch) for fusing late frames, oldest first.
        self._hist_t: list[float] = []
        self._hist: list[list[float]] = []
        self._fused = self._old = self._future = 0
        self._latency_max = 0.0
        self._waiting: list[MocapSample] = []
        self.state: RobotState | None = None
        """The latest estimate (None until the first motion-capture frame)."""

    @property
    def started(self) -> bool:
        """True once a motion-capture frame has given the base its first pose."""
        return self._started

    def counters(self) -> EstimatorCounters:
        """How many frames were fused or dropped."""
        return EstimatorCounters(self._fused, self._old, self._future, self._latency_max)

    def _q(self) -> list[float]:
        b = self._base
        base = b if self._free else b[:2]
        return [*base, *self._joints]

    def _v(self, base_v: tuple[float, ...]) -> list[float]:
        return [*base_v, *self._joint_v]

    def update(
        self,
        hip: JointSample,
        knee: JointSample,
        mocap: Iterable[MocapSample] = (),
        *,
        stance: bool = False,
        pitch_acc: float = 0.0,
    ) -> RobotState | None:
        """One tick at the boards' rate; ``stance`` says the foot is taken as pinned,
        ``pitch_acc`` is the body's pitch acceleration the controller's model predicts.

        Returns the new estimate, or None before the first motion-capture frame.
        """
        t = max(hip.t_s, knee.t_s)
        if not all(math.isfinite(x) for x in (t, hip.link_rad, knee.link_rad)):
            raise BalanceError("joint samples must be finite")
        frames = sorted(mocap, key=lambda m: m.t_capture_s)
        if not self._started:
            if not frames:
                self._joints = [hip.link_rad, knee.link_rad]
                self._t = t
                return None
            first = frames[-1]
            self._base = [first.x_m, first.z_m, first.pitch_rad if self._free else 0.0]
            self._joints = [hip.link_rad, knee.link_rad]
            self._t = t
            self._started = True
            frames = []
        dt = t - self._t
        if dt < 0.0:
            raise BalanceError(f"joint samples went back in time by {-dt:.6f} s")
        by_momentum = self._free and self.gains.momentum_pitch_rate
        if by_momentum:
            momentum = self._momentum(self._pitch_rate, stance)
        if dt > 0.0:
            self._advance_joints(hip.link_rad, knee.link_rad, dt)
        self._t = t
        if by_momentum:
            if stance:
                # About the rolling foot's centre: gravity's moment, and the transport term
                # m v_foot v_cz of a moving reference point (the GRF's own moment about the
                # centre, -r F_x, is a few hundredths of that).
                roll = self._rolling_foot_vx(self._pitch_rate)
                momentum += (
                    dt * self._mass * (GRAVITY * self._momentum_lever() + roll * self._com_v[1])
                )
            self._pitch_rate = self._rate_for_momentum(momentum, stance)
        elif self._free and math.isfinite(pitch_acc):
            self._pitch_rate += pitch_acc * dt
        base_v = self._predict(dt, stance)
        if self._waiting:
            frames = [*self._waiting, *frames]
            self._waiting = []
        for frame in frames:
            self._fuse(frame, stance)
        self._remember()
        self.state = self._make_state(base_v, stance)
        return self.state

    def _advance_joints(self, hip_rad: float, knee_rad: float, dt: float) -> None:
        a = 1.0 - math.exp(-2.0 * math.pi * self.gains.joint_velocity_hz * dt)
        for k, angle in enumerate((hip_rad, knee_rad)):
            raw = (angle - self._joints[k]) / dt
            self._joint_v[k] += a * (raw - self._joint_v[k])
            self._joints[k] = angle

    def _momentum_lever(self) -> float:
        """x of the centre of mass relative to the foot (gravity's lever about the foot)."""
        q = self._q()
        com = self.dyn.world_p_com(self._data, q)
        foot = self.dyn.world_p_foot(self._data, q)
        return float(com[0] - foot[0])

    def _momentum(self, pitch_rate: float, stance: bool) -> float:
        """Angular momentum about +y at this pitch rate and the present joint state: about
        the centre of mass in flight, about the rolling foot's centre in stance."""
        q = self._q()
        if not stance:
            v = self._v((0.0, 0.0, pitch_rate))  # L_c does not depend on the translation
            return float(self.dyn.centroidal_momentum(self._data, q, v)[4])
        jac = np.asarray(self.dyn.world_J_foot(self._data, q))[_XZ]
        rhs = -(jac[:, 3:] @ np.asarray(self._joint_v)) - jac[:, 2] * pitch_rate
        rhs[0] += self._rolling_foot_vx(pitch_rate)
        v = self._v((float(rhs[0]), float(rhs[1]), pitch_rate))
        h = np.asarray(self.dyn.centroidal_momentum(self._data, q, v))
        com = self.dyn.world_p_com(self._data, q)
        foot = self.dyn.world_p_foot(self._data, q)
        # L_foot = L_c + ((c - f) x m v_c)_y, with (a x b)_y = a_z b_x - a_x b_z.
        rx, rz = float(com[0] - foot[0]), float(com[2] - foot[2])
        return float(h[4]) + rz * float(h[0]) - rx * float(h[2])

    def _rolling_foot_vx(self, pitch_rate: float) -> float:
        """Speed of the foot's centre along the ground while the ball rolls: r times the
        shank's world rate (pitch + hip + knee, all about +y)."""
        shank = sum(self._joint_v) + (pitch_rate if self._free else 0.0)
        return self._foot_r * shank

    def _rate_for_momentum(self, momentum: float, stance: bool) -> float:
        """The pitch rate that gives this angular momentum (it is affine in the rate)."""
        at0 = self._momentum(0.0, stance)
        slope = self._momentum(1.0, stance) - at0
        if abs(slope) < 1e-6:  # cannot happen with a body of finite inertia; keep the rate
            return self._pitch_rate
        return (momentum - at0) / slope

    def _relative_com_v(self, q: list[float]) -> tuple[float, float]:
        # CoM velocity from the joints and pitch rate alone (base translation at rest): the
        # linear centroidal momentum is m (v_base + this).
        base_v = (0.0, 0.0, self._pitch_rate) if self._free else (0.0, 0.0)
        h = self.dyn.centroidal_momentum(self._data, q, self._v(base_v))
        return float(h[0]) / self._mass, float(h[2]) / self._mass

    def _predict(self, dt: float, stance: bool) -> tuple[float, ...]:
        q = self._q()
        b = self._base
        if stance:
            # Rolling foot: J_base v_base = (r w_shank, 0) - J_joints v_joints.
            jac = np.asarray(self.dyn.world_J_foot(self._data, q))[_XZ]
            nb = self._nb
            rhs = -(jac[:, nb:] @ np.asarray(self._joint_v))
            if self._free:
                rhs -= jac[:, 2] * self._pitch_rate
            rhs[0] += self._rolling_foot_vx(self._pitch_rate)
            vx, vz = (float(x) for x in rhs)  # jac[:, :2] is the identity (slides x, z)
            rel = self._relative_com_v(q)
            a = self.gains.stance_velocity_blend
            self._com_v[0] += a * (vx + rel[0] - self._com_v[0])
            self._com_v[1] += a * (vz + rel[1] - self._com_v[1])
            vx, vz = self._com_v[0] - rel[0], self._com_v[1] - rel[1]
        else:
            self._com_v[1] -= GRAVITY * dt
            rel = self._relative_com_v(q)
            vx, vz = self._com_v[0] - rel[0], self._com_v[1] - rel[1]
        b[0] += vx * dt
        b[1] += vz * dt
        if self._free:
            b[2] += self._pitch_rate * dt
            return (vx, vz, self._pitch_rate)
        return (vx, vz)

    def _fuse(self, frame: MocapSample, stance: bool) -> None:
        g = self.gains
        t_c = frame.t_capture_s
        if t_c > self._t:
            # Stamped after the newest joint data: by less than the tolerance it is the same
            # instant seen by two clocks (over UDP the capture is stamped after the step whose
            # telemetry is the newest); beyond it the joint data lag (a busy host reading a
            # backlog of telemetry): the frame waits until they catch up.
            if t_c > self._t + self.gains.future_tolerance_s:
                if len(self._waiting) >= _MAX_WAITING:
                    self._waiting.pop(0)
                    self._future += 1
                self._waiting.append(frame)
                return
            t_c = self._t
        i = bisect.bisect_right(self._hist_t, t_c) - 1
        if i < 0 or t_c < self._t - g.history_s:
            self._old += 1
            return
        then = self._hist[i]
        ex, ez = frame.x_m - then[1], frame.z_m - then[2]
        ep = frame.pitch_rad - then[3] if self._free else 0.0
        a = g.position_gain
        for entry in self._hist[i:]:
            entry[1] += a * ex
            entry[2] += a * ez
            entry[3] += a * ep
        b = self._base
        b[0] += a * ex
        b[1] += a * ez
        if self._free:
            b[2] += a * ep
            self._pitch_rate += g.pitch_rate_gain_per_s * ep
        if not stance:
            self._com_v[0] += g.velocity_gain_per_s * ex
            self._com_v[1] += g.velocity_gain_per_s * ez
        self._fused += 1
        self._latency_max = max(self._latency_max, self._t - t_c)

    def _remember(self) -> None:
        t = self._t
        self._hist_t.append(t)
        self._hist.append([t, *self._base])
        cut = bisect.bisect_left(self._hist_t, t - self.gains.history_s)
        if cut > 64:  # trim in chunks: list deletion at the front is O(n)
            del self._hist_t[:cut]
            del self._hist[:cut]

    def _make_state(self, base_v: tuple[float, ...], stance: bool) -> RobotState:
        q = frozen(self._q())
        v = frozen(self._v(base_v))
        dyn, data = self.dyn, self._data
        terms = dyn.terms(data, q, v)
        com = terms.world_p_com
        h = terms.centroidal_momentum
        foot = dyn.world_p_foot(data, q)
        foot_v = np.asarray(dyn.world_J_foot(data, q))[_XZ] @ v
        return RobotState(
            t_s=self._t,
            q=q,
            v=v,
            com_xz=(float(com[0]), float(com[2])),
            com_v_xz=(float(h[0]) / self._mass, float(h[2]) / self._mass),
            foot_xz=(float(foot[0]), float(foot[2])),
            foot_v_xz=(0.0, 0.0) if stance else (float(foot_v[0]), float(foot_v[1])),
            angular_momentum_nms=float(h[4]),
        )
