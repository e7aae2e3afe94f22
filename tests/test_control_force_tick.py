"""The fused force and hybrid tick (``backend.control.force_tick``) against the library's
laws: both replayed on the same recorded frames of a closed-loop stand run, torques equal to
1e-9 on every tick (pressing, and sliding at mu 1, where the friction fed forward and the
knee's share of the hip spring's lag act); what the tick refuses at construction, and a bad
frame interval refused mid-run without moving the loop's memory. About 1-3 s.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from backend.control.compliance import (
    ConstraintFrame,
    ForceState,
    HybridGains,
    StiffnessEstimate,
    contact_jacobian2,
    explicit_force_control,
    hybrid_control,
    spring_lag_compensation,
)
from backend.control.controllers import FORCE_GAINS, PLATE_GUESS_N_PER_M, SERVO_RAD_S, ForceLaw
from backend.control.errors import ControlError
from backend.control.force_tick import ForceTick
from backend.control.leg import frozen
from backend.control.sensing import LegReading, LegSensing, contact_force_floats
from backend.control.stand import sea_leg
from backend.control.tasks import StandTask
from backend.hyposea import HypoSeaParams
from drivers.messages import Telemetry
from sim.params import TrueParams
from tests.control_rig import stand_ticks


def library_torques(
    controller: str,
    task_name: str,
    params: HypoSeaParams,
    start: tuple[Telemetry, Telemetry],
    frames: list[tuple[Telemetry, Telemetry, int]],
    friction: float,
) -> list[np.ndarray]:
    """The law as ``compliance`` states it, tick by tick on the recorded frames."""
    leg = sea_leg(params)
    hip0, knee0 = start
    task = StandTask(task_name, leg, np.array([hip0.twin_pos, knee0.twin_pos]) * 1e-5)
    sensing = LegSensing(params)
    # The law's own gains, frame and offset: what the fused tick was given.
    law = ForceLaw(leg, hybrid=controller == "hybrid", friction=friction)
    gains, frame, offset = law.gains, law.frame, law.offset
    assert frame.aligned and frame.position_axes == (controller == "hybrid", False)
    state = ForceState.start(PLATE_GUESS_N_PER_M)
    out_tau = []
    for hip, knee, stamp in frames:
        r = sensing.read(hip, knee, stamp)
        ref = task.reference(r.t_s)
        terms = leg.terms(r.q, r.v)
        f = contact_force_floats(leg, r, offset, terms)
        wanted = (0.0, ref.normal_force_n)
        if controller == "force":
            out = explicit_force_control(
                leg, gains.force, wanted, f, state, r.q, r.v, r.dt_s, terms=terms
            )
            tau = out.tau_nm
        else:
            out = hybrid_control(
                leg, gains, frame, ref.foot, wanted, f, state, r.q, r.v, r.dt_s,
                contact_offset_m=offset, terms=terms, friction=friction,
            )  # fmt: skip
            jac_c = contact_jacobian2(terms.floats.jacobian, offset)
            h, k = out.tau_nm.tolist()
            e_h, e_k = r.spring_torque_nm.tolist()
            tau = np.array(spring_lag_compensation((h, k), (e_h, e_k), jac_c))
        state = out.state
        out_tau.append(np.asarray(tau))
    return out_tau


@pytest.mark.parametrize(
    ("controller", "task", "ticks"), [("force", "press", 800), ("hybrid", "scrape", 1800)]
)
def test_the_fused_tick_gives_the_library_laws_torques(
    controller: str, task: str, ticks: int
) -> None:
    params, start, frames, fused = stand_ticks(controller, task, ticks, friction=1.0)
    reference = library_torques(controller, task, params, start, frames, friction=1.0)
    fused_a, reference_a = np.array(fused), np.array(reference)
    assert np.abs(fused_a).max() > 1.0  # the leg really pushed
    np.testing.assert_allclose(fused_a, reference_a, rtol=0.0, atol=1e-9)


def test_the_fused_tick_refuses_what_it_cannot_run_at_construction() -> None:
    leg = sea_leg(TrueParams().hyposea)
    state = ForceState.start(PLATE_GUESS_N_PER_M)
    w = SERVO_RAD_S
    gains = HybridGains(frozen([w * w, 0.0]), frozen([2.0 * w, 0.0]), FORCE_GAINS)
    hybrid, force = (
        ConstraintFrame.make(0.0, (True, False)),
        ConstraintFrame.make(0.0, (False, False)),
    )
    offset = (0.0, -0.02)
    for tick_frame in (hybrid, force):  # what it runs
        ForceTick(leg, gains, tick_frame, state, offset)
    frames = [
        ConstraintFrame.make(0.3, (True, False)),  # tilted: the rotations it leaves out
        ConstraintFrame.make(0.0, (False, True)),
        ConstraintFrame.make(0.0, (True, True)),
    ]
    for frame in frames:
        with pytest.raises(ControlError, match=r"fixed world frame only.*\(True, False\) or"):
            ForceTick(leg, gains, frame, state, offset)
    nan_x = HybridGains(frozen([float("nan"), 0.0]), gains.kv_per_s, FORCE_GAINS)
    with pytest.raises(ControlError, match="position gains along x must be finite"):
        ForceTick(leg, nan_x, hybrid, state, offset)
    three = HybridGains(frozen([w * w, 0.0, 0.0]), gains.kv_per_s, FORCE_GAINS)
    with pytest.raises(ControlError, match=r"position gains must be 2 per axis"):
        ForceTick(leg, three, hybrid, state, offset)
    with pytest.raises(ControlError, match="friction"):
        ForceTick(leg, gains, hybrid, state, offset, friction=-1.0)
    one = ForceState(frozen([0.0]), state.estimates[:1])
    with pytest.raises(ControlError, match=r"ForceState needs 2 estimates \(x, z\), got 1"):
        ForceTick(leg, gains, hybrid, one, offset)
    four = ForceState(state.integral_ns, state.estimates * 2)
    with pytest.raises(ControlError, match=r"ForceState needs 2 estimates \(x, z\), got 4"):
        ForceTick(leg, gains, force, four, offset)
    short = ForceState(frozen([0.0]), state.estimates)
    with pytest.raises(ControlError, match=r"ForceState needs 2 integrals \(x, z\), got 1"):
        ForceTick(leg, gains, force, short, offset)
    bad_offsets: list[Any] = [
        (0.0, float("nan")),
        (0.0, -0.02, 0.0),
        ("0.0", "-0.02"),
        "ab",
        None,
        [[0.0], [-0.02, 0.0]],
    ]
    for bad in bad_offsets:
        with pytest.raises(ControlError, match=r"contact offset must be 2 finite numbers \(x, z\)"):
            ForceTick(leg, gains, hybrid, state, bad)


def _recorded_readings(
    controller: str, task_name: str, ticks: int
) -> tuple[ForceLaw, ForceLaw, StandTask, list[LegReading]]:
    """Two fresh force laws of ``controller`` and the readings of a recorded stand run."""
    params, (hip0, knee0), frames, _ = stand_ticks(controller, task_name, ticks, friction=1.0)
    leg = sea_leg(params)
    task = StandTask(task_name, leg, np.array([hip0.twin_pos, knee0.twin_pos]) * 1e-5)
    sensing = LegSensing(params)
    readings = [sensing.read(hip, knee, stamp) for hip, knee, stamp in frames]
    hybrid = controller == "hybrid"
    laws = (ForceLaw(leg, hybrid=hybrid, friction=1.0), ForceLaw(leg, hybrid=hybrid, friction=1.0))
    return laws[0], laws[1], task, readings


def _memory(law: ForceLaw) -> tuple[list[float], tuple[StiffnessEstimate, ...]]:
    state = law.state
    return state.integral_ns.tolist(), state.estimates


@pytest.mark.parametrize(("controller", "task_name"), [("force", "press"), ("hybrid", "scrape")])
def test_a_bad_dt_is_refused_before_the_loops_memory_moves(controller: str, task_name: str) -> None:
    clean, hit, task, readings = _recorded_readings(controller, task_name, 120)
    bad_at = 60  # pressing by then: the integral and the estimates have moved
    for k, r in enumerate(readings):
        ref = task.reference(r.t_s)
        if k == bad_at:
            before = _memory(hit)
            assert before[0] != [0.0, 0.0]
            for dt in (float("nan"), 0.0, -1e-3, float("inf"), -float("inf")):
                with pytest.raises(ControlError, match="dt_s must be a finite number > 0"):
                    hit.torque(replace(r, dt_s=dt), task, ref)
                assert _memory(hit) == before
        # The ticks after the refused ones are those of a run that never saw them.
        assert clean.torque(r, task, ref).tolist() == hit.torque(r, task, ref).tolist()
    assert _memory(clean) == _memory(hit)
