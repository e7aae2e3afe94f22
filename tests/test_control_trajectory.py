"""Trajectory generation: boundary conditions, via-point continuity, blends and validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.control import ControlError, blended_path, cubic, quintic, via_point_path
from drivers.errors import JimiError

finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(finite, finite, finite, finite, finite, finite, st.floats(0.05, 5.0), finite)
def test_quintic_meets_every_boundary_condition(
    p0: float, pf: float, v0: float, vf: float, a0: float, af: float, tf: float, t0: float
) -> None:
    traj = quintic(
        p0,
        pf,
        tf,
        start_velocity=v0,
        end_velocity=vf,
        start_acceleration=a0,
        end_acceleration=af,
        t0_s=t0,
    )
    start, end = traj.sample(t0), traj.sample(t0 + tf)
    scale = 1.0 + max(abs(p0), abs(pf)) / tf**2
    np.testing.assert_allclose(
        [start.position[0], start.velocity[0], start.acceleration[0]], [p0, v0, a0], atol=1e-9
    )
    np.testing.assert_allclose(
        [end.position[0], end.velocity[0], end.acceleration[0]],
        [pf, vf, af],
        atol=1e-9 * scale * 100,
    )


def test_cubic_vector_boundaries_and_rest_to_rest_formula() -> None:
    traj = cubic([0.1, -0.2], [0.7, 0.4], 1.5, start_velocity=[0.2, 0.0], end_velocity=[0.0, -1.0])
    s0, s1 = traj.sample(0.0), traj.sample(1.5)
    np.testing.assert_allclose(s0.position, [0.1, -0.2])
    np.testing.assert_allclose(s0.velocity, [0.2, 0.0])
    np.testing.assert_allclose(s1.position, [0.7, 0.4], atol=1e-12)
    np.testing.assert_allclose(s1.velocity, [0.0, -1.0], atol=1e-12)
    # The notes' rest-to-rest cubic: a2 = 3 (f - 0) / tf^2, a3 = -2 (f - 0) / tf^3.
    rest = cubic(0.0, 2.0, 2.0)
    np.testing.assert_allclose(rest.coefficients[:, 0], [0.0, 0.0, 1.5, -0.5])
    # Held outside the interval.
    assert rest.sample(-1.0).position[0] == 0.0
    assert rest.sample(9.0).position[0] == pytest.approx(2.0)


@pytest.mark.parametrize("method", ["heuristic", "spline"])
def test_via_point_paths_pass_every_via_with_continuous_velocity(method: str) -> None:
    times = [0.0, 0.6, 1.1, 2.0, 2.4]
    points = np.array([[0.0, 1.0], [0.5, 0.8], [0.4, 1.3], [1.2, 1.3], [1.0, 0.5]])
    path = via_point_path(times, points, method=method)  # type: ignore[arg-type]
    eps = 1e-9
    for t, p in zip(times, points, strict=True):
        np.testing.assert_allclose(path.sample(t).position, p, atol=1e-12)
    for t in times[1:-1]:
        before, after = path.sample(t - eps), path.sample(t + eps)
        np.testing.assert_allclose(before.velocity, after.velocity, atol=1e-6)
        if method == "spline":
            np.testing.assert_allclose(before.acceleration, after.acceleration, atol=1e-5)
    np.testing.assert_allclose(path.sample(0.0).velocity, 0.0)
    np.testing.assert_allclose(path.sample(2.4).velocity, 0.0, atol=1e-12)


def test_heuristic_via_velocity_rule() -> None:
    # Slopes +1 then -1: sign change, velocity 0. Slopes +1 then +3: average 2.
    path = via_point_path([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 0.0, 3.0])
    assert path.sample(1.0).velocity[0] == pytest.approx(0.0)
    path = via_point_path([0.0, 1.0, 2.0], [0.0, 1.0, 4.0])
    assert path.sample(1.0).velocity[0] == pytest.approx(2.0)


def test_blends_meet_their_constraints() -> None:
    times = [0.0, 1.0, 2.0, 3.0]
    points = np.array([[0.0, 0.0], [1.0, -0.5], [1.5, -0.5], [0.0, 0.2]])
    acc = np.array([4.0, 3.0])
    path = blended_path(times, points, acc)
    ts = np.linspace(0.0, 3.0, 3001)
    samples = [path.sample(t) for t in ts]
    pos = np.array([s.position for s in samples])
    vel = np.array([s.velocity for s in samples])
    accel = np.array([s.acceleration for s in samples])
    # Starts and ends at the end points, at rest.
    np.testing.assert_allclose(pos[0], points[0], atol=1e-12)
    np.testing.assert_allclose(pos[-1], points[-1], atol=1e-9)
    np.testing.assert_allclose(vel[[0, -1]], 0.0, atol=1e-9)
    # Accelerations are either zero (linear segments) or the given magnitude (blends).
    for j in range(2):
        mags = np.abs(accel[:, j])
        assert np.all(np.isclose(mags, 0.0) | np.isclose(mags, acc[j]))
    # Velocity is continuous (no jumps beyond what the acceleration allows in one step).
    assert np.abs(np.diff(vel, axis=0)).max() <= acc.max() * (ts[1] - ts[0]) * 1.0001
    # Interior linear segments have the slopes between the via points (notes eq. 7.24).
    mid = path.sample(1.5)  # the 1 -> 2 segment of axis 0 is linear there
    assert mid.velocity[0] == pytest.approx(0.5)
    assert mid.position[0] == pytest.approx(1.25)


def test_two_point_blend_and_its_minimum_acceleration() -> None:
    path = blended_path([0.0, 2.0], [0.0, 1.0], 2.0)
    assert path.sample(2.0).position[0] == pytest.approx(1.0)
    assert path.sample(1.0).position[0] == pytest.approx(0.5)
    with pytest.raises(ControlError, match="at least 1 is needed"):
        blended_path([0.0, 2.0], [0.0, 1.0], 0.5)  # 4 |dp| / T^2 = 1


def test_impossible_blends_say_the_minimum_needed() -> None:
    times, points = [0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 1.5, 0.0]
    with pytest.raises(ControlError, match=r"at least 3\.5\d* is needed") as info:
        blended_path(times, points, 2.1)
    need = float(str(info.value).rsplit("at least ", 1)[1].split()[0])
    blended_path(times, points, need * 1.0001)  # just above the minimum works


def test_validation_errors() -> None:
    assert issubclass(ControlError, JimiError)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ControlError, match="duration"):
            cubic(0.0, 1.0, bad)
    with pytest.raises(ControlError, match="strictly increasing"):
        via_point_path([0.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ControlError, match="strictly increasing"):
        blended_path([0.0, 2.0, 1.0], [0.0, 1.0, 2.0], 10.0)
    with pytest.raises(ControlError, match="components"):
        quintic([0.0, 1.0], [1.0, 2.0, 3.0], 1.0)
    with pytest.raises(ControlError, match="finite"):
        quintic(float("nan"), 1.0, 1.0)
    with pytest.raises(ControlError, match="> 0"):
        blended_path([0.0, 1.0], [0.0, 1.0], -5.0)
    with pytest.raises(ControlError, match="method"):
        via_point_path([0.0, 1.0], [0.0, 1.0], method="bezier")  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=2, max_size=6),
    st.floats(0.2, 2.0),
    st.floats(1.05, 3.0),
)
def test_any_feasible_blend_reaches_the_end_at_rest_with_bounded_acceleration(
    knots: list[float], step_s: float, margin: float
) -> None:
    times = [i * step_s for i in range(len(knots))]
    try:
        blended_path(times, knots, 1e-6)
        need = 1e-6
    except ControlError as exc:
        need = float(str(exc).rsplit("at least ", 1)[1].split()[0])
    acc = need * margin + 1e-9
    path = blended_path(times, knots, acc)
    end = path.sample(times[-1])
    assert end.position[0] == pytest.approx(knots[-1], abs=1e-9)
    assert end.velocity[0] == pytest.approx(0.0, abs=1e-9)
    ts = np.linspace(times[0], times[-1], 200)
    vel = np.array([path.sample(t).velocity[0] for t in ts])
    acc_seen = np.array([abs(path.sample(t).acceleration[0]) for t in ts])
    assert acc_seen.max() <= acc * (1 + 1e-9)
    assert np.abs(np.diff(vel)).max() <= acc * (ts[1] - ts[0]) * (1 + 1e-6) + 1e-12
