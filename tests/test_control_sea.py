"""The HypoSEA torque loop: inverse of the hypocycloid curve and rotor setpoints."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.control import ControlError
from backend.control.sea import (
    RAD_PER_COUNT,
    deflection_for_torque,
    leg_rotor_setpoints,
    reachable_torque_nm,
    rotor_setpoint,
    spring_peak,
)
from backend.hyposea import (
    HypoSeaParams,
    spring_stiffness,
    spring_torque,
    spring_torque_and_stiffness,
)

PARAMS = HypoSeaParams()
#: Without the mechanical stop the inverse runs right up to the curve's peak.
UNSTOPPED = HypoSeaParams(max_deflection_rad=3.0)


def _torque(q_e: float, p: HypoSeaParams) -> float:
    return spring_torque(q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)


@pytest.mark.parametrize("pretension_m", [0.0, 0.005, 0.010, 0.020])
def test_the_peak_is_where_the_stiffness_vanishes(pretension_m: float) -> None:
    p = HypoSeaParams(pretension_m=pretension_m)
    peak = spring_peak(p)
    assert 90.0 < math.degrees(peak.deflection_rad) <= 120.0 + 1e-9
    assert (
        abs(spring_stiffness(peak.deflection_rad, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m))
        < 1e-3
    )
    assert peak.torque_nm >= max(_torque(peak.deflection_rad + d, p) for d in (-0.01, 0.01))


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0), st.sampled_from([PARAMS, UNSTOPPED, HypoSeaParams(pretension_m=0.0)]))
def test_inverse_round_trips_spring_torque_below_the_peak(
    fraction: float, p: HypoSeaParams
) -> None:
    tau = fraction * reachable_torque_nm(p)
    cmd = deflection_for_torque(tau, p)
    assert not cmd.saturated
    assert _torque(cmd.deflection_rad, p) == pytest.approx(tau, abs=1e-9)
    assert abs(cmd.deflection_rad) <= min(spring_peak(p).deflection_rad, p.max_deflection_rad)


def test_beyond_the_peak_is_refused_or_saturated() -> None:
    peak = spring_peak(UNSTOPPED)
    with pytest.raises(ControlError, match="peak"):
        deflection_for_torque(peak.torque_nm * 1.01, UNSTOPPED)
    with pytest.raises(ControlError, match="peak"):
        deflection_for_torque(-peak.torque_nm * 1.01, UNSTOPPED)
    sat = deflection_for_torque(-1000.0, UNSTOPPED, saturate=True)
    assert sat.saturated and sat.torque_nm < 0.0
    assert sat.torque_nm == pytest.approx(-0.999 * peak.torque_nm)
    assert _torque(sat.deflection_rad, UNSTOPPED) == pytest.approx(sat.torque_nm, abs=1e-9)
    # With the HypoSEA-v2's stop at pi/2 the stroke ends before the peak.
    limit = reachable_torque_nm(PARAMS)
    assert limit == pytest.approx(_torque(math.pi / 2, PARAMS))
    with pytest.raises(ControlError, match="deflection limit"):
        deflection_for_torque(limit + 0.1, PARAMS)
    with pytest.raises(ControlError, match="finite"):
        deflection_for_torque(math.nan, PARAMS)


def test_rotor_setpoint_in_counts() -> None:
    sp = rotor_setpoint(30.0, 0.5, PARAMS)
    q_e = sp.deflection.deflection_rad
    assert sp.rotor_rad == pytest.approx(PARAMS.gear_ratio * (0.5 + q_e))
    assert sp.counts == round(sp.rotor_rad / RAD_PER_COUNT)
    assert abs(sp.counts * RAD_PER_COUNT - sp.rotor_rad) <= 0.5 * RAD_PER_COUNT
    zero = rotor_setpoint(0.0, -0.25, PARAMS)
    assert zero.deflection.deflection_rad == 0.0
    assert zero.counts == round(PARAMS.gear_ratio * -0.25 / RAD_PER_COUNT)
    hip, knee = leg_rotor_setpoints((5.0, -12.0), (-0.5, 1.4), PARAMS)
    assert hip.deflection.torque_nm == 5.0 and knee.deflection.deflection_rad < 0.0
    with pytest.raises(ControlError, match="link angle"):
        rotor_setpoint(1.0, math.inf, PARAMS)


def test_the_torque_and_stiffness_pair_is_the_two_functions_to_the_bit() -> None:
    """The torque loop's Newton step reads both from one sine and cosine: the same floats."""
    k, r = PARAMS.spring_k_n_per_m, PARAMS.spring_r_m
    for pre in (0.0, PARAMS.pretension_m):
        for q in [i * 0.01 for i in range(-200, 201)]:
            pair = spring_torque_and_stiffness(q, k, r, pre)
            assert pair == (spring_torque(q, k, r, pre), spring_stiffness(q, k, r, pre))
