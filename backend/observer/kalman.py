"""The real-time HypoSEA observer: a Kalman filter per channel, telemetry in, Estimate out.

Every channel (rotor angle, deflection, link angle, motor current, supply voltage, the applied
motor voltage, and the spring and gravity torques of the raw angles) has a kinematic state
``[x, dx, ddx]`` with ``x`` measured, and every channel runs the same linear filter
(``ObserverTuning.method``):

- ``"kalman"`` (default): the steady-state Kalman filter of the white-jerk model (process
  noise of each channel = its sensor variance times one factor, so all channels share one
  gain), then an output stage: a third-order chain of exact differences that tracks the
  Kalman value, rate and acceleration (triple pole at ``output_hz``);
- ``"consistent"``: a critically damped third-order state-variable filter, exact differences.

Either way the outputs' rates and accelerations are exact differences of their values, all
three centred on the previous sample (its value, central rate and second difference). One and
the same filter on every channel is what makes the power balance a test of the model rather
than of the filter: it commutes with the model's linear relations, so ``L di/dt + R i + K_T w
= v`` holds between the estimates when it holds between the signals, at one common lag, and a
wrong R or K_T shows as a power error. A bare Kalman filter's rate and acceleration lag
differently from its value, which alone leaves 12-42 % in the bench's Total error; with the
output stage it is under 1 %. Rates and
accelerations come from the data, never from the model (a model-based filter would close the
balances by construction, whatever the parameters). See docs/power-balance.md.

Derived values use ``backend.hyposea`` (deflection convention, spring torque) and the
observer parameters; ``t_ext`` is the link's torque residual, low-passed (a random-walk
state, whose steady-state filter is first order) with ``ObserverTuning.ext_time_constant_s``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from backend.hyposea import spring_torque
from backend.observer.errors import ObserverError
from backend.observer.params import GRAVITY_M_S2, ObserverParams
from drivers.frozen import quick_constructor
from drivers.messages import COUNTS_PER_RAD, PWM_FULL_SCALE


class TelemetryLike(Protocol):
    """The telemetry fields the observer reads (``drivers.messages.Telemetry`` has them)."""

    @property
    def position(self) -> int: ...
    @property
    def deflection(self) -> int: ...
    @property
    def twin_pos(self) -> int: ...
    @property
    def real_current_ma(self) -> int: ...
    @property
    def v_supply_mv(self) -> int: ...
    @property
    def pwm(self) -> int: ...


@dataclass(frozen=True, slots=True)
class ObserverTuning:
    """How the filter trades noise for delay (not a physical parameter)."""

    bandwidth_hz: float = 15.0
    """Bandwidth of every channel's filter [Hz]: for "kalman", the jerk density
    ``(2 pi bandwidth)^6 * r * dt`` for a sensor variance r per sample; for "consistent", the
    triple pole at 2 pi bandwidth rad/s (25 Hz suits it). Both close the bench's balances to
    under 2 % at 2 kHz (docs/power-balance.md); higher lets quantisation noise in."""
    ext_time_constant_s: float = 0.2
    """Time constant of the external-torque estimate: faster link residuals stay in the
    Link balance error, slower ones are booked as ``t_ext``."""
    settle_s: float = 0.05
    """Time after the first frame during which ``Estimate.settled`` is False."""
    method: str = "kalman"
    """"kalman" (default): per channel, the steady-state Kalman filter of the white-jerk
    model followed by an output stage whose rate and acceleration are exact differences of its
    value. "consistent": a critically damped third-order state-variable filter with the same
    exact differences. On the bench both close the balances under 2 %; the Kalman filter
    keeps them closed when frames are lost (1 % lost: 2.0 % against 7.8 %), the consistent
    one when the host's dt jitters (0.3 %: 1.8 % against 2.5 %); docs/power-balance.md."""
    output_hz: float = 10.0
    """"kalman" only: triple pole of the output stage that turns the Kalman state into
    exactly differenced outputs [Hz]."""
    electrical_lead: int = 0
    """1: a frame's current and duty act with the previous frame's angles (a board whose
    current sample is one period later than its encoders'), so the angles are held back one
    frame to pair them; 0: they act together, as in the emulator (``sim.sea_plant``).
    ``jimi identify`` reports which a recording shows (``electrical_lead_samples``)."""
    link_from_deflection: bool = True
    """True: the link angle follows from rotor and deflection, ``q_l = (q_e - q_r/g1)/g2``
    (the Spring balance then closes by construction). False: it is the link encoder
    (``twin_pos``, no offset), and the Spring balance checks the two sensors against each other."""

    def __post_init__(self) -> None:
        if self.method not in ("consistent", "kalman"):
            raise ObserverError(
                f"tuning method must be 'consistent' or 'kalman', got {self.method!r}"
            )
        if self.electrical_lead not in (0, 1) or isinstance(self.electrical_lead, bool):
            raise ObserverError(
                f"tuning electrical_lead must be 0 or 1, got {self.electrical_lead!r}"
            )
        if not isinstance(self.link_from_deflection, bool):
            raise ObserverError("tuning link_from_deflection must be True or False")
        for name in ("bandwidth_hz", "ext_time_constant_s", "settle_s", "output_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ObserverError(f"tuning {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0 or (value == 0 and name != "settle_s"):
                raise ObserverError(f"tuning {name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class Estimate:
    """The panel's ESTIMATED VALUES of one HypoSEA at one instant (SI units)."""

    time_s: float
    """Sum of the dt given to the observer since its first frame [s]: the filter's clock at
    the latest frame. The real-time filter's values, rate and acceleration are centred one
    frame back, at the previous frame (time_s minus that frame's dt); the smoother's estimates
    are stamped with their own sample."""
    q_r: float
    """Rotor (motor shaft) angle [rad]."""
    dq_r: float
    """Rotor speed [rad/s]."""
    ddq_r: float
    """Rotor acceleration [rad/s^2]."""
    q_l: float
    """Link angle, 0 hanging down [rad]."""
    dq_l: float
    """Link speed [rad/s]."""
    ddq_l: float
    """Link acceleration [rad/s^2]."""
    q_e: float
    """Spring deflection [rad]."""
    dq_e: float
    """Deflection rate [rad/s]."""
    t_e: float
    """Spring torque tau_e(q_e) [Nm] (on the link: -g2 * t_e; on the rotor: -t_e / g1)."""
    t_g: float
    """Gravity torque m_l g l_l sin(q_l) [Nm], the torque the link needs to hold still."""
    t_ext: float
    """External torque on the link (positive speeds it up) [Nm], low-passed residual."""
    v_s: float
    """Supply voltage [V]."""
    v_a: float
    """Applied motor voltage duty * v_s [V], centred on the sample instant."""
    i_m: float
    """Motor current [A]."""
    di_m: float
    """Motor current rate [A/s]."""
    settled: bool
    """False while the filter is still converging after its first frame."""


_new_estimate = quick_constructor(Estimate)  # one per frame (drivers.frozen)


def steady_gain(dt: float, bandwidth_hz: float) -> tuple[float, float, float]:
    """Steady-state Kalman gain of the white-jerk model ``[x, dx, ddx]`` measuring x.

    The measurement variance is normalised to 1, so the gain is the same for every channel
    whose process noise is scaled by its own sensor variance.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
    f = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    s = (2 * math.pi * bandwidth_hz) ** 6 * dt
    q = s * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    # The predicted covariance solves the filter Riccati equation
    # P = F P (I + G P)^-1 F' + Q with G = H' H (unit measurement variance): solved by the
    # structure-preserving doubling algorithm, which converges quadratically (a few dozen
    # 3 x 3 steps instead of thousands of Riccati iterations).
    a = f.T.copy()
    g = np.zeros((3, 3))
    g[0, 0] = 1.0
    x = q.copy()
    eye = np.eye(3)
    for _ in range(100):
        w = np.linalg.inv(eye + g @ x)
        a_w = a @ w
        new_x = x + a.T @ x @ w @ a
        g = g + a_w @ g @ a.T
        a = a_w @ a
        converged = np.allclose(new_x, x, rtol=1e-13, atol=0.0)
        x = new_x
        if converged:
            break
    gain = x[:, 0] / (x[0, 0] + 1.0)
    return float(gain[0]), float(gain[1]), float(gain[2])


#: Steps per octave of the sample times the Kalman gain is computed at (0.27 % apart).
_GAIN_STEPS_PER_OCTAVE = 256


@functools.lru_cache(maxsize=64)
def _gain_at(step: int, bandwidth_hz: float) -> tuple[float, float, float]:
    return steady_gain(2.0 ** (step / _GAIN_STEPS_PER_OCTAVE), bandwidth_hz)


def _gain_near(dt: float, bandwidth_hz: float) -> tuple[float, float, float]:
    """``steady_gain`` at the nearest of a fine geometric grid of sample times.

    A host estimates dt from board stamps, so it changes a little from frame to frame; the
    gain (tens of ms to iterate) is remembered per grid point instead of recomputed each
    frame. All channels share it, so the filter stays one and the same on every channel.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
    return _gain_at(round(math.log2(dt) * _GAIN_STEPS_PER_OCTAVE), bandwidth_hz)


class _Channel:
    """One kinematic filter: value, rate and acceleration of one signal."""

    __slots__ = ("ddx", "dx", "kddx", "kdx", "kx", "x")

    def __init__(self, x: float) -> None:
        self.x = x
        self.dx = 0.0
        self.ddx = 0.0
        # The Kalman filter's own state (method "kalman"); x, dx, ddx are then its outputs.
        self.kx = x
        self.kdx = 0.0
        self.kddx = 0.0

    def kalman(
        self, z: float, dt: float, k: tuple[float, float, float], g: tuple[float, float, float]
    ) -> None:
        """Kalman step (predict by dt at constant acceleration, correct with z), then the
        output stage: ``x, dx, ddx`` follow the Kalman state as a chain of exact differences
        driven by its acceleration, pulled onto its rate and value with gains g1, g2."""
        k0, k1, k2 = k
        g0, g1, g2 = g
        kddx = self.kddx
        kdx = self.kdx + dt * kddx
        kx = self.kx + dt * (self.kdx + 0.5 * dt * kddx)
        e = z - kx
        self.kx = kx = kx + k0 * e
        self.kdx = kdx = kdx + k1 * e
        self.kddx = kddx = kddx + k2 * e
        ddx = self.ddx
        self.ddx = ddx + dt * (g0 * (kx - self.x) + g1 * (kdx - self.dx) + g2 * (kddx - ddx))
        self.dx += dt * self.ddx
        self.x += dt * self.dx

    def consistent(self, z: float, dt: float, c0: float, c1: float, c2: float) -> None:
        """One step of d3x/dt3 = c0 (z - x) - c1 dx - c2 ddx as a chain of exact differences.

        After the step, ``dx`` is (x_k - x_{k-1}) / dt and ``ddx`` is (dx_k - dx_{k-1}) / dt.
        """
        self.ddx += dt * (c0 * (z - self.x) - c1 * self.dx - c2 * self.ddx)
        self.dx += dt * self.ddx
        self.x += dt * self.dx


class HypoSeaObserver:
    """The real-time observer of one HypoSEA board: telemetry frames in, ``Estimate`` out."""

    def __init__(self, params: ObserverParams, tuning: ObserverTuning | None = None) -> None:
        self.params = params
        self.tuning = tuning or ObserverTuning()
        self._gain_dt = -1.0
        self._gain = (0.0, 0.0, 0.0)
        self._channels: tuple[_Channel, ...] = ()
        self._held: tuple[float, float, float, float, float] | None = None
        self._v_prev = 0.0
        self._t_ext = 0.0
        self._time = 0.0
        self.estimate: Estimate | None = None
        """The latest estimate (None before the first frame)."""

    def reset(self) -> None:
        """Forget the state: the next frame starts the filter again."""
        self._channels = ()
        self._held = None
        self._t_ext = 0.0
        self._time = 0.0
        self.estimate = None

    def update(self, frame: TelemetryLike, dt: float) -> Estimate:
        """Take one telemetry frame, ``dt`` seconds after the previous one; the new estimate.

        ``frame.pwm`` is the duty the board applies from this sample on; the voltage at the
        sample instant is the mean of it and the previous duty (the voltage steps there).
        """
        p = self.params
        q_r = (frame.position - p.position_offset) / COUNTS_PER_RAD
        q_e = (frame.deflection - p.deflection_offset) / COUNTS_PER_RAD
        if self.tuning.link_from_deflection:
            q_l = (q_e - q_r / p.g1_reduction) / p.g2_reduction
        else:
            q_l = frame.twin_pos / COUNTS_PER_RAD
        i_m = frame.real_current_ma * 1e-3
        v_s = frame.v_supply_mv * 1e-3
        v_now = frame.pwm / PWM_FULL_SCALE * v_s
        # The spring and gravity torques are filtered as channels of their own, from the raw
        # angles: the filter is linear, so the model's equations (linear in t_e, sin q_l and
        # the rates) then hold between the filtered terms exactly, however nonlinear the
        # spring; the torque of a filtered angle would differ by the filter's distortion.
        t_e_raw = spring_torque(q_e, p.k_e, p.r, p.p)
        sin_raw = math.sin(q_l)
        if self.tuning.electrical_lead:
            # The frame's current and duty act with the previous frame's angles: pair them.
            mechanical = (q_r, q_e, q_l, t_e_raw, sin_raw)
            q_r, q_e, q_l, t_e_raw, sin_raw = self._held or mechanical
            self._held = mechanical
        channels = self._channels
        if not channels:
            self._v_prev = v_now
            channels = self._channels = tuple(
                _Channel(z) for z in (q_r, q_e, q_l, i_m, v_s, v_now, t_e_raw, sin_raw)
            )
        else:
            if not (math.isfinite(dt) and dt > 0):
                raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
            v_a = 0.5 * (v_now + self._v_prev)
            self._v_prev = v_now
            measured = (q_r, q_e, q_l, i_m, v_s, v_a, t_e_raw, sin_raw)
            if self.tuning.method == "kalman":
                if dt != self._gain_dt:
                    self._gain = _gain_near(dt, self.tuning.bandwidth_hz)
                    self._gain_dt = dt
                gain = self._gain
                w = 2 * math.pi * self.tuning.output_hz
                stage = (w * w * w, 3 * w * w, 3 * w)
                for channel, z in zip(channels, measured, strict=True):
                    channel.kalman(z, dt, gain, stage)
            else:
                w = 2 * math.pi * self.tuning.bandwidth_hz
                c0, c1, c2 = w * w * w, 3 * w * w, 3 * w
                for channel, z in zip(channels, measured, strict=True):
                    channel.consistent(z, dt, c0, c1, c2)
            self._time += dt
        # Both methods end in exact differences: dx = (x_k - x_{k-1}) / dt and ddx, the second
        # difference, is centred on x_{k-1}. So report the three at that sample: x_{k-1}, the
        # central rate (x_k - x_{k-2}) / 2 dt and ddx. (Centred on the last interval instead,
        # the acceleration was a whole sample older than value and rate: measured, that alone
        # left 0.95 % of the link power in the bench's Link error; now 0.08 %.)
        h = dt if self._time > 0.0 else 0.0
        values = [(c.x - h * c.dx, c.dx - 0.5 * h * c.ddx, c.ddx) for c in channels]
        rotor, defl, link, current, supply, voltage, spring, sine = values
        q_e_f, dq_e_f = defl[0], defl[1]
        t_e = spring[0]
        t_g = p.m_l * GRAVITY_M_S2 * p.l_l * sine[0]
        if self._time > 0.0:
            # Link residual: what the model cannot explain of J_l ddq_l.
            residual = p.j_l * link[2] + p.b_l * link[1] + t_g + p.g2_reduction * t_e
            a = 1.0 - math.exp(-dt / self.tuning.ext_time_constant_s)
            self._t_ext += a * (residual - self._t_ext)
        est = _new_estimate(
            self._time,
            rotor[0],
            rotor[1],
            rotor[2],
            link[0],
            link[1],
            link[2],
            q_e_f,
            dq_e_f,
            t_e,
            t_g,
            self._t_ext,
            supply[0],
            voltage[0],
            current[0],
            current[1],
            self._time >= self.tuning.settle_s,
        )
        self.estimate = est
        return est
