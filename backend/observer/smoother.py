"""Model-based fixed-lag smoothing with the fourth-order central-difference matrix (seed 000, IV).

Each channel's samples ``y`` (the channels of ``backend.observer.kalman``) are smoothed by the
least-squares problem of the seed, ``[C; model rows] x = [y; B u]``, with the kinematic model
of every channel (``dx = D x``, ``ddx = D dx``, jerk ``D ddx`` driven by noise) and ``D`` the
fourth-order central-difference matrix, rows ``[1/12, -2/3, 0, 2/3, -1/12] / h``. Eliminating
the rates leaves ``min |x - y|^2 + mu |D^3 x|^2``, whose solution away from the ends of a
window is one symmetric (zero-phase) kernel: it is computed once, and smoothing is a
convolution. Rates and accelerations are then ``D x`` and ``D D x``.

As in the real-time observer, every channel gets the same linear operator, so the model's
linear relations hold between the smoothed estimates; unlike it, there is no lag at all
(the price is a delay of ``lag`` samples, or a recorded run). The kinematic model does not
depend on the observer parameters, so identification on smoothed data needs no iteration
between the two; a model with the actuator's own A, B would.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.hyposea import spring_torque
from backend.observer.errors import ObserverError
from backend.observer.kalman import Estimate, TelemetryLike
from backend.observer.params import GRAVITY_M_S2, ObserverParams
from drivers.messages import COUNTS_PER_RAD, PWM_FULL_SCALE

#: The fourth-order central difference, times h: x'_k = sum(STENCIL[j] * x_{k+j-2}) / h.
STENCIL = (1 / 12, -2 / 3, 0.0, 2 / 3, -1 / 12)


def central_difference_matrix(n: int, h: float) -> NDArray[np.float64]:
    """The seed's n x n fourth-order central-difference matrix (second order at the ends)."""
    if n < 5:
        raise ObserverError(f"the difference matrix needs at least 5 samples, got {n}")
    d = np.zeros((n, n))
    for k in range(2, n - 2):
        d[k, k - 2 : k + 3] = STENCIL
    for k in (1, n - 2):
        d[k, k - 1], d[k, k + 1] = -0.5, 0.5
    d[0, 0:3] = (-1.5, 2.0, -0.5)
    d[n - 1, n - 3 : n] = (0.5, -2.0, 1.5)
    return d / h


def smoothing_kernel(lag: int, bandwidth_hz: float, h: float) -> NDArray[np.float64]:
    """The zero-phase kernel (2 lag + 1 taps) of ``min |x - y|^2 + mu |D^3 x|^2``.

    ``mu = (2 pi bandwidth)^-6``: the gain is 1/2 near ``bandwidth_hz``. Constants, ramps and
    parabolas pass unchanged (the truncated kernel is corrected to keep them). The result is
    read-only and remembered (a pure function of its arguments; building it inverts a
    (4 lag + 1)^2 matrix, about a second at the default lag).
    """
    return _kernel(lag, bandwidth_hz, h)


@functools.lru_cache(maxsize=8)
def _kernel(lag: int, bandwidth_hz: float, h: float) -> NDArray[np.float64]:
    if lag < 2:
        raise ObserverError(f"lag must be at least 2 samples, got {lag}")
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0 and math.isfinite(h) and h > 0):
        raise ObserverError(f"bandwidth and step must be > 0, got {bandwidth_hz!r}, {h!r}")
    # A window twice as long as the kernel keeps its ends' one-sided rows away from the centre.
    n = 4 * lag + 1
    d = central_difference_matrix(n, h)
    d3 = d @ d @ d
    mu = (2 * math.pi * bandwidth_hz) ** -6
    inverse = np.linalg.inv(np.eye(n) + mu * d3.T @ d3)
    centre = 2 * lag
    kernel = inverse[centre, centre - lag : centre + lag + 1]
    # Truncation leaves a little of the tails' weight and second moment: restore both with
    # the smallest correction, so that constants and parabolas pass exactly (odd moments
    # are zero by symmetry).
    k2 = np.arange(-lag, lag + 1, dtype=np.float64) ** 2
    moments = np.vstack([np.ones_like(k2), k2])
    missing = np.array([1.0, 0.0]) - moments @ kernel
    out: NDArray[np.float64] = np.asarray(
        kernel + moments.T @ np.linalg.solve(moments @ moments.T, missing), dtype=np.float64
    )
    out.setflags(write=False)
    return out


def derivative(x: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    """D x in the interior (fourth-order central difference); the two samples at each end
    are second order."""
    out = np.empty_like(x)
    out[2:-2] = (x[:-4] / 12 - 2 * x[1:-3] / 3 + 2 * x[3:-1] / 3 - x[4:] / 12) / h
    out[1] = (x[2] - x[0]) / (2 * h)
    out[-2] = (x[-1] - x[-3]) / (2 * h)
    out[0] = (x[1] - x[0]) / h
    out[-1] = (x[-1] - x[-2]) / h
    return out


#: Samples on each side of the smoothed one, by default (the smoother's delay, or window).
DEFAULT_LAG = 150


def min_samples(lag: int = DEFAULT_LAG) -> int:
    """The shortest run ``smooth`` takes with a kernel of ``lag``: the window and its edges."""
    return 2 * lag + 9


@dataclass(frozen=True, slots=True)
class Smoothed:
    """One smoothed channel: value, rate and acceleration at every sample."""

    x: NDArray[np.float64]
    dx: NDArray[np.float64]
    ddx: NDArray[np.float64]


def smooth(
    y: Sequence[float] | NDArray[np.float64], kernel: NDArray[np.float64], h: float
) -> Smoothed:
    """Smooth one channel; the first and last ``lag + 4`` samples see the padding."""
    values = np.asarray(y, dtype=np.float64)
    lag = len(kernel) // 2
    if len(values) < min_samples(lag):
        raise ObserverError(
            f"need at least {min_samples(lag)} samples to smooth, got {len(values)}"
        )
    padded = np.pad(values, lag, mode="edge")
    x = np.convolve(padded, kernel[::-1], mode="valid")
    dx = derivative(x, h)
    return Smoothed(x, dx, derivative(dx, h))


def smooth_run(
    frames: Sequence[TelemetryLike],
    dt: float,
    params: ObserverParams,
    *,
    bandwidth_hz: float = 10.0,
    lag: int = DEFAULT_LAG,
    ext_time_constant_s: float = 0.2,
    electrical_lead: int = 0,
) -> list[Estimate]:
    """Smoothed estimates of a recorded run of frames taken every ``dt`` seconds.

    Channels and conventions are those of ``HypoSeaObserver`` (the link follows from rotor
    and deflection). The defaults (10 Hz, 75 ms at 2 kHz) suit identification on the bench:
    zero phase, so a low bandwidth costs no lag. Estimates whose window reaches past either
    end of the run are dropped; ``t_ext`` is the link residual averaged over
    ``ext_time_constant_s`` (centred).

    The spring torque ``t_e`` and the gravity torque ``t_g`` are the smoothed torques of the
    raw samples, not the torques of the smoothed angles: smoothing is linear, so the model's
    equations (linear in ``t_e``, ``sin q_l``, the rates) then hold between the smoothed terms
    exactly, however nonlinear the spring and however fast the swing.

    ``electrical_lead``: by how many samples the frames' electrical channels (current, PWM,
    supply) lead the encoders, i.e. the current of frame ``k + lead`` is the one acting with
    the angles of frame ``k`` (a sampling-time offset of the board; see
    ``backend.observer.identify``, which estimates it). The run loses ``|lead|`` samples.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
    if not (math.isfinite(ext_time_constant_s) and ext_time_constant_s > 0):
        raise ObserverError(f"ext_time_constant_s must be > 0, got {ext_time_constant_s!r}")
    p = params
    raw = np.array(
        [(f.position, f.deflection, f.real_current_ma, f.v_supply_mv, f.pwm) for f in frames],
        dtype=np.float64,
    )
    if len(raw) == 0:
        raise ObserverError("no frames to smooth")
    if not -10 <= electrical_lead <= 10:
        raise ObserverError(f"electrical_lead must be in -10..10 samples, got {electrical_lead}")
    if electrical_lead:
        n = len(raw) - abs(electrical_lead)
        if n <= 0:
            raise ObserverError(f"{len(raw)} frames are too few for a lead of {electrical_lead}")
        a, b = (0, electrical_lead) if electrical_lead > 0 else (-electrical_lead, 0)
        raw = np.column_stack([raw[a : a + n, :2], raw[b : b + n, 2:]])
    q_r = (raw[:, 0] - p.position_offset) / COUNTS_PER_RAD
    q_e = (raw[:, 1] - p.deflection_offset) / COUNTS_PER_RAD
    q_l = (q_e - q_r / p.g1_reduction) / p.g2_reduction
    i_m = raw[:, 2] * 1e-3
    v_s = raw[:, 3] * 1e-3
    v_now = raw[:, 4] / PWM_FULL_SCALE * v_s
    # The duty changes at the sample: the voltage there is the mean of before and after.
    v_a = 0.5 * (v_now + np.concatenate([v_now[:1], v_now[:-1]]))
    kernel = smoothing_kernel(lag, bandwidth_hz, dt)
    rotor, defl, link, current, supply, voltage = (
        smooth(y, kernel, dt) for y in (q_r, q_e, q_l, i_m, v_s, v_a)
    )
    raw_t_e = np.array([spring_torque(q, p.k_e, p.r, p.p) for q in q_e.tolist()])
    t_e = smooth(raw_t_e, kernel, dt).x
    t_g = p.m_l * GRAVITY_M_S2 * p.l_l * smooth(np.sin(q_l), kernel, dt).x
    residual = p.j_l * link.ddx + p.b_l * link.dx + t_g + p.g2_reduction * t_e
    edge = lag + 4
    inner = slice(edge, len(raw) - edge)
    width = 2 * (round(ext_time_constant_s / dt) // 2) + 1  # odd: the average is centred
    # Averaged over the estimates kept only: the window reaches past them, and the residual
    # where the smoother's window leaves the run is not the link's (it had put 14-38 % of
    # the link power into the Link error of a bench run's last 0.2 s).
    t_ext = np.zeros(len(raw))
    kept = residual[inner]
    if len(kept):
        padded = np.pad(kept, width // 2, mode="edge")
        t_ext[inner] = np.convolve(padded, np.ones(width) / width, "valid")
    # Columns to Python floats in one go (per-element float() costs more than the smoothing).
    columns = [
        c[inner].tolist()
        for c in (
            rotor.x, rotor.dx, rotor.ddx, link.x, link.dx, link.ddx, defl.x, defl.dx,
            t_e, t_g, t_ext, supply.x, voltage.x, current.x, current.dx,
        )
    ]  # fmt: skip
    times = (np.arange(len(raw))[inner] * dt).tolist()
    return [
        Estimate(t, qr, wr, ar, ql, wl, al, qe, we, te, tg, tx, vs, va, im, di, True)
        for t, qr, wr, ar, ql, wl, al, qe, we, te, tg, tx, vs, va, im, di in zip(
            times, *columns, strict=True
        )
    ]


class FixedLagSmoother:
    """The smoother of ``smooth_run`` on a stream: each frame in, the estimate of the frame
    ``lag + 4`` samples earlier out (None until the window is full).

    Values, rates and accelerations equal ``smooth_run``'s for the same run; ``t_ext`` is the
    link residual low-passed with ``ext_time_constant_s`` (causal, as in the observer).
    """

    def __init__(
        self,
        params: ObserverParams,
        dt: float,
        *,
        bandwidth_hz: float = 10.0,
        lag: int = DEFAULT_LAG,
        ext_time_constant_s: float = 0.2,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ObserverError(f"dt must be a finite time > 0 s, got {dt!r}")
        if not (math.isfinite(ext_time_constant_s) and ext_time_constant_s > 0):
            raise ObserverError(f"ext_time_constant_s must be > 0, got {ext_time_constant_s!r}")
        self.params = params
        self.dt = dt
        self.lag = lag
        self._kernel = smoothing_kernel(lag, bandwidth_hz, dt)
        # Raw samples of the six channels; the newest is the last column.
        self._window = np.zeros((6, 2 * lag + 9))
        self._count = 0
        self._v_prev = 0.0
        self._t_ext = 0.0
        self._ext_gain = 1.0 - math.exp(-dt / ext_time_constant_s)

    @property
    def delay_s(self) -> float:
        """How far behind the newest frame the estimates are [s]."""
        return (self.lag + 4) * self.dt

    def update(self, frame: TelemetryLike) -> Estimate | None:
        """Take the next frame (``dt`` after the previous one)."""
        p = self.params
        q_r = (frame.position - p.position_offset) / COUNTS_PER_RAD
        q_e = (frame.deflection - p.deflection_offset) / COUNTS_PER_RAD
        v_s = frame.v_supply_mv * 1e-3
        v_now = frame.pwm / PWM_FULL_SCALE * v_s
        v_a = 0.5 * (v_now + (self._v_prev if self._count else v_now))
        self._v_prev = v_now
        window = self._window
        window[:, :-1] = window[:, 1:]
        window[:, -1] = (
            q_r,
            q_e,
            (q_e - q_r / p.g1_reduction) / p.g2_reduction,
            frame.real_current_ma * 1e-3,
            v_s,
            v_a,
        )
        self._count += 1
        if self._count < window.shape[1]:
            return None
        # Smoothed values at the centre +-4 samples, then two central differences.
        x = np.lib.stride_tricks.sliding_window_view(window, len(self._kernel), axis=1)
        x = x @ self._kernel
        h = self.dt
        dx = (x[:, :-4] / 12 - 2 * x[:, 1:-3] / 3 + 2 * x[:, 3:-1] / 3 - x[:, 4:] / 12) / h
        ddx = (dx[:, 0] / 12 - 2 * dx[:, 1] / 3 + 2 * dx[:, 3] / 3 - dx[:, 4] / 12) / h
        value = x[:, 4].tolist()
        rate = dx[:, 2].tolist()
        acc = ddx.tolist()
        t_e = spring_torque(value[1], p.k_e, p.r, p.p)
        t_g = p.m_l * GRAVITY_M_S2 * p.l_l * math.sin(value[2])
        residual = p.j_l * acc[2] + p.b_l * rate[2] + t_g + p.g2_reduction * t_e
        self._t_ext += self._ext_gain * (residual - self._t_ext)
        return Estimate(
            (self._count - 1 - (self.lag + 4)) * h,
            value[0],
            rate[0],
            acc[0],
            value[2],
            rate[2],
            acc[2],
            value[1],
            rate[1],
            t_e,
            t_g,
            self._t_ext,
            value[4],
            value[5],
            value[3],
            rate[3],
            True,
        )
