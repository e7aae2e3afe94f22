"""Trajectory generation: polynomials, via-point paths and linear segments with parabolic blends.

Every trajectory is vector-valued (one component per joint, or per Cartesian axis of the foot)
and samples position, velocity and acceleration at any time. Before its start a trajectory holds
its first sample, after its end its last one, so a servo loop may keep sampling it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from backend.arrays import frozen as _frozen
from backend.control.errors import ControlError
from drivers.frozen import quick_constructor

FloatArray = npt.NDArray[np.float64]


def _vector(name: str, value: npt.ArrayLike, dim: int | None = None) -> FloatArray:
    """A finite 1-D float vector (a scalar becomes a 1-vector), of length ``dim`` if given."""
    a = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if a.ndim != 1 or not np.isfinite(a).all():
        raise ControlError(f"{name} must be a finite scalar or 1-D vector, got {value!r}")
    if dim is not None and a.shape != (dim,):
        if a.shape == (1,):
            return _frozen(np.full(dim, a[0]))
        raise ControlError(f"{name} must have {dim} components, got {a.shape[0]}")
    return _frozen(a)


def _duration(duration_s: float) -> float:
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ControlError(f"duration must be a finite number > 0 s, got {duration_s!r}")
    return float(duration_s)


@dataclass(frozen=True, slots=True)
class TrajectorySample:
    """Desired position, velocity and acceleration at one time."""

    t_s: float
    """Time of the sample."""
    position: FloatArray
    """Desired position (joint angles, or foot coordinates)."""
    velocity: FloatArray
    """Its time derivative."""
    acceleration: FloatArray
    """Its second time derivative."""


#: Sampled on every tick (plain stores, not object.__setattr__ per field).
_sample = quick_constructor(TrajectorySample)


class Trajectory(Protocol):
    """Anything that samples a desired motion over [t_start_s, t_end_s]."""

    @property
    def t_start_s(self) -> float:
        """First time of the motion."""
        ...

    @property
    def t_end_s(self) -> float:
        """Last time of the motion."""
        ...

    def sample(self, t_s: float) -> TrajectorySample:
        """Position, velocity and acceleration at ``t_s`` (held outside the interval)."""
        ...


@dataclass(frozen=True, slots=True)
class Polynomial:
    """One polynomial segment p(t) = sum_k c_k (t - t0)^k, vector-valued."""

    t0_s: float
    """Start time."""
    duration_s: float
    """Length of the segment."""
    coefficients: FloatArray
    """(order + 1) x dim, lowest power first."""
    _rows: tuple[tuple[tuple[float, ...], ...], ...] = field(init=False, repr=False, compare=False)
    _ends: tuple[tuple[FloatArray, FloatArray, FloatArray], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        # The coefficients of p, p' and p'' as Python floats, highest power first, once:
        # ``sample`` runs every servo tick, and Horner's rule then needs no branch.
        c = self.coefficients.tolist()
        derivatives = (
            [tuple(row) for row in c],
            [tuple(k * x for x in c[k]) for k in range(1, len(c))],
            [tuple(k * (k - 1) * x for x in c[k]) for k in range(2, len(c))],
        )
        zero = tuple(0.0 for _ in c[0])
        rows = tuple(tuple(reversed(d)) if d else (zero,) for d in derivatives)
        object.__setattr__(self, "_rows", rows)
        # The samples held before the start and after the end (a servo holds them for long).
        # The samples' rows too, so that a held sample makes no new views.
        ends = (self._evaluate(0.0), self._evaluate(self.duration_s))
        object.__setattr__(self, "_ends", tuple((e[0], e[1], e[2]) for e in ends))

    @property
    def t_start_s(self) -> float:
        """Start time."""
        return self.t0_s

    @property
    def t_end_s(self) -> float:
        """End time."""
        return self.t0_s + self.duration_s

    def sample(self, t_s: float) -> TrajectorySample:
        """Evaluate position, velocity and acceleration at the clamped local time."""
        tau = t_s - self.t0_s
        if tau <= 0.0 or tau >= self.duration_s:
            p, v, a = self._ends[0 if tau <= 0.0 else 1]
            return _sample(t_s, p, v, a)
        buf = self._evaluate(tau)
        return _sample(t_s, buf[0], buf[1], buf[2])

    def _evaluate(self, tau: float) -> FloatArray:
        """(position, velocity, acceleration) rows at local time ``tau``, read-only."""
        # Horner's rule on Python floats: for a few coefficients of a few axes it is several
        # times faster than numpy's per-call overhead (a servo loop samples every tick).
        out: list[tuple[float, ...]] = []
        for rows in self._rows:  # p, p', p''
            if len(rows[0]) == 2:  # the leg's plane or its two joints: unrolled
                a, b = rows[0]
                for c0, c1 in rows[1:]:
                    a = a * tau + c0
                    b = b * tau + c1
                out.append((a, b))
            else:
                value = list(rows[0])
                for row in rows[1:]:
                    for j, c in enumerate(row):
                        value[j] = value[j] * tau + c
                out.append(tuple(value))
        # One read-only buffer; the three fields are views of it.
        return _frozen(out)


def _boundary(
    duration_s: float, start: npt.ArrayLike, end: npt.ArrayLike, **derivatives: npt.ArrayLike
) -> tuple[float, FloatArray, FloatArray, dict[str, FloatArray]]:
    """Validated duration, end points and boundary derivatives of one polynomial segment.

    Every derivative takes the start's dimension (a scalar applies to every component).
    """
    tf = _duration(duration_s)
    p0 = _vector("start", start)
    dim = p0.shape[0]
    return (
        tf,
        p0,
        _vector("end", end, dim),
        {name: _vector(name, value, dim) for name, value in derivatives.items()},
    )


def cubic(
    start: npt.ArrayLike,
    end: npt.ArrayLike,
    duration_s: float,
    *,
    start_velocity: npt.ArrayLike = 0.0,
    end_velocity: npt.ArrayLike = 0.0,
    t0_s: float = 0.0,
) -> Polynomial:
    """The cubic through two points with given boundary velocities (notes eq. 7.3-7.6)."""
    tf, p0, pf, d = _boundary(
        duration_s, start, end, start_velocity=start_velocity, end_velocity=end_velocity
    )
    v0, vf = d["start_velocity"], d["end_velocity"]
    a2 = 3.0 * (pf - p0) / tf**2 - (2.0 * v0 + vf) / tf
    a3 = -2.0 * (pf - p0) / tf**3 + (v0 + vf) / tf**2
    return Polynomial(float(t0_s), tf, _frozen(np.stack((p0, v0, a2, a3))))


def quintic(
    start: npt.ArrayLike,
    end: npt.ArrayLike,
    duration_s: float,
    *,
    start_velocity: npt.ArrayLike = 0.0,
    end_velocity: npt.ArrayLike = 0.0,
    start_acceleration: npt.ArrayLike = 0.0,
    end_acceleration: npt.ArrayLike = 0.0,
    t0_s: float = 0.0,
) -> Polynomial:
    """The quintic with given boundary positions, velocities and accelerations."""
    tf, p0, pf, b = _boundary(
        duration_s,
        start,
        end,
        start_velocity=start_velocity,
        end_velocity=end_velocity,
        start_acceleration=start_acceleration,
        end_acceleration=end_acceleration,
    )
    v0, vf = b["start_velocity"], b["end_velocity"]
    a0, af = b["start_acceleration"], b["end_acceleration"]
    d = pf - p0
    c3 = (20.0 * d - (8.0 * vf + 12.0 * v0) * tf - (3.0 * a0 - af) * tf**2) / (2.0 * tf**3)
    c4 = (-30.0 * d + (14.0 * vf + 16.0 * v0) * tf + (3.0 * a0 - 2.0 * af) * tf**2) / (2.0 * tf**4)
    c5 = (12.0 * d - 6.0 * (vf + v0) * tf - (a0 - af) * tf**2) / (2.0 * tf**5)
    return Polynomial(float(t0_s), tf, _frozen(np.stack((p0, v0, a0 / 2.0, c3, c4, c5))))


@dataclass(frozen=True, slots=True)
class PiecewisePath:
    """Consecutive segments sharing their end times (a multi-segment path)."""

    segments: tuple[Polynomial, ...]
    """Segments in time order, each starting where the previous one ends."""

    def __post_init__(self) -> None:
        if not self.segments:
            raise ControlError("a path needs at least one segment")

    @property
    def t_start_s(self) -> float:
        """Start of the first segment."""
        return self.segments[0].t0_s

    @property
    def t_end_s(self) -> float:
        """End of the last segment."""
        return self.segments[-1].t_end_s

    def sample(self, t_s: float) -> TrajectorySample:
        """Sample the segment that holds ``t_s`` (the later one at a shared boundary)."""
        starts = [s.t0_s for s in self.segments]
        i = max(bisect.bisect_right(starts, t_s) - 1, 0)
        return self.segments[i].sample(t_s)


@dataclass(frozen=True, slots=True)
class StackedPath:
    """Independent 1-D paths side by side (blends of each axis switch at their own times)."""

    parts: tuple[PiecewisePath, ...]
    """One scalar path per component."""

    @property
    def t_start_s(self) -> float:
        """Earliest start."""
        return min(p.t_start_s for p in self.parts)

    @property
    def t_end_s(self) -> float:
        """Latest end."""
        return max(p.t_end_s for p in self.parts)

    def sample(self, t_s: float) -> TrajectorySample:
        """Concatenate the components' samples."""
        samples = [p.sample(t_s) for p in self.parts]
        return TrajectorySample(
            t_s,
            _frozen(np.concatenate([s.position for s in samples])),
            _frozen(np.concatenate([s.velocity for s in samples])),
            _frozen(np.concatenate([s.acceleration for s in samples])),
        )


def _knots(times_s: npt.ArrayLike, points: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[:, None]
    if t.ndim != 1 or t.shape[0] < 2 or p.ndim != 2 or p.shape[0] != t.shape[0]:
        raise ControlError(
            f"need >= 2 knot times and as many points, got times {t.shape}, points {p.shape}"
        )
    if not (np.isfinite(t).all() and np.isfinite(p).all()):
        raise ControlError("knot times and points must be finite")
    if not (np.diff(t) > 0.0).all():
        raise ControlError(f"knot times must be strictly increasing, got {t.tolist()}")
    return t, p


def via_point_path(
    times_s: npt.ArrayLike,
    points: npt.ArrayLike,
    *,
    start_velocity: npt.ArrayLike = 0.0,
    end_velocity: npt.ArrayLike = 0.0,
    method: Literal["heuristic", "spline"] = "heuristic",
) -> PiecewisePath:
    """Cubic segments through every via point with continuous velocity.

    ``heuristic`` (the notes' rule): a via velocity is zero where the slopes of the two
    adjacent segments change sign (or one is flat), else their average; acceleration jumps at
    the vias. ``spline``: via velocities chosen so acceleration is continuous too (a clamped
    cubic spline, one tridiagonal solve per path).
    """
    t, p = _knots(times_s, points)
    n, dim = p.shape
    h = np.diff(t)
    slopes = np.diff(p, axis=0) / h[:, None]
    vel = np.zeros((n, dim))
    vel[0] = _vector("start_velocity", start_velocity, dim)
    vel[-1] = _vector("end_velocity", end_velocity, dim)
    if method == "heuristic":
        for i in range(1, n - 1):
            left, right = slopes[i - 1], slopes[i]
            same = np.sign(left) * np.sign(right) > 0.0
            vel[i] = np.where(same, 0.5 * (left + right), 0.0)
    elif method == "spline":
        if n > 2:
            # Acceleration continuity at via i: h_i v_{i-1} + 2 (h_{i-1} + h_i) v_i
            # + h_{i-1} v_{i+1} = 3 (h_i s_{i-1} + h_{i-1} s_i).
            m = n - 2
            a = np.zeros((m, m))
            rhs = 3.0 * (h[1:, None] * slopes[:-1] + h[:-1, None] * slopes[1:])
            for k in range(m):
                i = k + 1
                a[k, k] = 2.0 * (h[i - 1] + h[i])
                if k > 0:
                    a[k, k - 1] = h[i]
                if k < m - 1:
                    a[k, k + 1] = h[i - 1]
            rhs[0] -= h[1] * vel[0]
            rhs[-1] -= h[n - 3] * vel[-1]
            vel[1:-1] = np.linalg.solve(a, rhs)
    else:
        raise ControlError(f"method must be 'heuristic' or 'spline', got {method!r}")
    return PiecewisePath(
        tuple(
            cubic(p[i], p[i + 1], h[i], start_velocity=vel[i], end_velocity=vel[i + 1], t0_s=t[i])
            for i in range(n - 1)
        )
    )


def _parabola(t0: float, dur: float, pos: float, vel: float, acc: float) -> Polynomial:
    return Polynomial(t0, dur, _frozen([[pos], [vel], [0.5 * acc]]))


def _blend_plan(t: FloatArray, p: FloatArray, acc: float) -> tuple[list[float], list[float]]:
    """Blend accelerations and durations of one axis (the notes' multi-segment LSPB).

    Raises ControlError naming the smallest acceleration magnitude that would work.
    """
    n = t.shape[0]
    td = np.diff(t)
    if n == 2:
        # One segment, symmetric blends: needs acc >= 4 |dp| / T^2 (equal sign = no line).
        d = p[1] - p[0]
        need = 4.0 * abs(d) / td[0] ** 2
        if acc < need * (1.0 - 1e-12):
            raise ControlError(f"blend acceleration {acc!r} too small: at least {need:.6g} needed")
        if d == 0.0:
            return [0.0, 0.0], [0.0, 0.0]
        a = math.copysign(acc, d)
        root = max(a * a * td[0] ** 2 - 4.0 * a * d, 0.0)
        tb = 0.5 * td[0] - math.sqrt(root) / (2.0 * abs(a))
        return [a, -a], [tb, tb]
    accs = [0.0] * n
    durs = [0.0] * n
    d_first = p[1] - p[0]
    d_last = p[-1] - p[-2]
    for d, dur in ((d_first, td[0]), (d_last, td[-1])):
        need = 2.0 * abs(d) / dur**2
        if acc < need * (1.0 - 1e-12):
            raise ControlError(f"blend acceleration {acc!r} too small: at least {need:.6g} needed")
    a1 = math.copysign(acc, d_first) if d_first else 0.0
    durs[0] = td[0] - math.sqrt(max(td[0] ** 2 - 2.0 * d_first / a1, 0.0)) if a1 else 0.0
    an = math.copysign(acc, -d_last) if d_last else 0.0
    durs[-1] = td[-1] - math.sqrt(max(td[-1] ** 2 + 2.0 * d_last / an, 0.0)) if an else 0.0
    accs[0], accs[-1] = a1, an
    lines = [(p[i + 1] - p[i]) / td[i] for i in range(n - 1)]
    lines[0] = d_first / (td[0] - 0.5 * durs[0]) if durs[0] < td[0] else 0.0
    lines[-1] = d_last / (td[-1] - 0.5 * durs[-1]) if durs[-1] < td[-1] else 0.0
    for k in range(1, n - 1):
        change = lines[k] - lines[k - 1]
        accs[k] = math.copysign(acc, change) if change else 0.0
        durs[k] = change / accs[k] if change else 0.0
    line_durs = [td[0] - durs[0] - 0.5 * durs[1]]
    line_durs += [td[k] - 0.5 * (durs[k] + durs[k + 1]) for k in range(1, n - 2)]
    line_durs += [td[-1] - durs[-1] - 0.5 * durs[-2]]
    if min(line_durs) < -1e-12:
        raise ControlError("blends overlap")
    return accs, durs


def _min_blend_acc(t: FloatArray, p: FloatArray, acc: float) -> float:
    """Smallest feasible blend acceleration of one axis, by bisection (feasibility is monotone)."""
    lo, hi = acc, max(acc, 1e-9)
    while True:
        try:
            _blend_plan(t, p, hi)
            break
        except ControlError:
            lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        try:
            _blend_plan(t, p, mid)
            hi = mid
        except ControlError:
            lo = mid
    return hi


def _blended_axis(t: FloatArray, p: FloatArray, acc: float) -> PiecewisePath:
    try:
        accs, durs = _blend_plan(t, p, acc)
    except ControlError as exc:
        need = _min_blend_acc(t, p, acc)
        raise ControlError(
            f"blend acceleration {acc:.6g} is impossible for knots {p.tolist()} at "
            f"{t.tolist()} s ({exc}): at least {need:.6g} is needed"
        ) from None
    n = t.shape[0]
    # Blend k spans [t_k - durs_k / 2, t_k + durs_k / 2], the first and last ones end at the knot.
    starts = [t[0]] + [t[k] - 0.5 * durs[k] for k in range(1, n - 1)] + [t[-1] - durs[-1]]
    if n == 2:
        starts = [t[0], t[-1] - durs[-1]]
    segments: list[Polynomial] = []
    pos, vel, now = float(p[0]), 0.0, float(t[0])
    for k in range(n):
        if starts[k] > now:  # the linear segment up to this blend
            dur = starts[k] - now
            segments.append(_parabola(now, dur, pos, vel, 0.0))
            pos, now = pos + vel * dur, starts[k]
        if durs[k] > 0.0:
            segments.append(_parabola(now, durs[k], pos, vel, accs[k]))
            pos += vel * durs[k] + 0.5 * accs[k] * durs[k] ** 2
            vel += accs[k] * durs[k]
            now += durs[k]
    if not segments:
        segments.append(_parabola(float(t[0]), float(t[-1] - t[0]), pos, 0.0, 0.0))
    return PiecewisePath(tuple(segments))


def blended_path(
    times_s: npt.ArrayLike, points: npt.ArrayLike, acceleration: npt.ArrayLike
) -> StackedPath:
    """Linear segments with parabolic blends, starting and ending at rest.

    ``acceleration`` is the blend acceleration magnitude (one per component, or one for all).
    The path starts at the first point and ends at the last; it passes near, not through, the
    interior via points (the blends round their corners). An acceleration too small for the
    timing raises ControlError with the minimum needed.
    """
    t, p = _knots(times_s, points)
    acc = _vector("acceleration", acceleration, p.shape[1])
    if not (acc > 0.0).all():
        raise ControlError(f"blend accelerations must be > 0, got {acc.tolist()}")
    return StackedPath(tuple(_blended_axis(t, p[:, j], float(acc[j])) for j in range(p.shape[1])))
