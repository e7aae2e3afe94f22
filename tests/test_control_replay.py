"""The tick's float paths against the laws written out with numpy and separate model queries,
replayed on the recorded frames of closed-loop stand runs (torques to 1e-9), and the torque
loop's COMMANDs against its per-joint records (``setpoints``). About 4 s.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backend.control.controllers import SERVO_RAD_S, STUDY_KP, STUDY_KV, Pid
from backend.control.joint import PdGains, PidGains, PidState, computed_torque, pid_step
from backend.control.leg import StandLeg
from backend.control.sea import TorqueLoop
from backend.control.sensing import LegReading, LegSensing
from backend.control.stand import sea_leg
from backend.control.tasks import StandTask
from backend.control.trajectory import TrajectorySample
from backend.hyposea import HypoSeaParams
from tests.control_rig import stand_ticks


def _replayed(
    controller: str, task_name: str, ticks: int, gains: Any = None
) -> tuple[HypoSeaParams, StandLeg, StandTask, list[LegReading], np.ndarray]:
    """(leg, task, readings, torques of the tick) of a recorded closed-loop run (``gains``:
    the controller's, assigned before the first tick)."""
    params, (hip0, knee0), frames, torques = stand_ticks(controller, task_name, ticks, gains=gains)
    leg = sea_leg(params)
    task = StandTask(task_name, leg, np.array([hip0.twin_pos, knee0.twin_pos]) * 1e-5)
    task.plan_joints()
    sensing = LegSensing(params)
    readings = [sensing.read(hip, knee, stamp) for hip, knee, stamp in frames]
    return params, leg, task, readings, np.array(torques)


@pytest.mark.parametrize(
    "variant", ["pd", "pd_gravity", "pd_velocity", "pd_velocity_gravity", "pd_full_dynamics"]
)
def test_the_pd_variants_give_the_study_laws_torques(variant: str) -> None:
    _, leg, task, readings, torques = _replayed(variant, "swing", 400)
    kp, kv = np.array(STUDY_KP), np.array(STUDY_KV)
    for r, tau in zip(readings, torques, strict=True):
        ref = task.joint_reference(r.t_s, task.reference(r.t_s).foot)
        e = ref.position - r.q
        velocity_ref = "velocity" in variant or variant == "pd_full_dynamics"
        want = kp * e + kv * ((ref.velocity if velocity_ref else 0.0) - r.v)
        if variant.endswith("gravity"):
            want = want + leg.gravity(ref.position)
        if variant == "pd_full_dynamics":
            p, v, a = ref.position, ref.velocity, ref.acceleration
            want = want + leg.mass_matrix(p) @ a + leg.coriolis_v(p, v) + leg.gravity(p)
            want = want + leg.friction(v)
        np.testing.assert_allclose(tau, want, rtol=0.0, atol=1e-9)


def _partitioned(
    leg: StandLeg, kp: np.ndarray, kv: np.ndarray, r: LegReading, ref: TrajectorySample
) -> np.ndarray:
    """tau = M (qdd_d + Kv e' + Kp e) + C qd + g + F, with numpy and separate model queries."""
    servo = ref.acceleration + kv * (ref.velocity - r.v) + kp * (ref.position - r.q)
    want = leg.mass_matrix(r.q) @ servo + leg.coriolis_v(r.q, r.v) + leg.gravity(r.q)
    return np.asarray(want + leg.friction(r.v))


def test_computed_torque_gives_the_partitioned_laws_torques() -> None:
    _, leg, task, readings, torques = _replayed("computed_torque", "line", 400)
    w = SERVO_RAD_S
    equal_kp, equal_kv = np.full(2, w * w), np.full(2, 2.0 * w)
    # Gains unequal per joint (and kp apart from kv), so that a joint index mixed up in the
    # unrolled servo shows; the swapped gains must give other torques for that to hold.
    kp, kv = np.array([900.0, 250.0]), np.array([60.0, 18.0])
    unequal = PdGains.make((900.0, 250.0), (60.0, 18.0))
    swap_gap = 0.0
    for r, tau in zip(readings, torques, strict=True):
        ref = task.joint_reference(r.t_s, task.reference(r.t_s).foot)
        np.testing.assert_allclose(
            tau, _partitioned(leg, equal_kp, equal_kv, r, ref), rtol=0.0, atol=1e-9
        )
        got = computed_torque(unequal, leg, ref, r.q, r.v)
        np.testing.assert_allclose(got, _partitioned(leg, kp, kv, r, ref), rtol=0.0, atol=1e-9)
        swapped = _partitioned(leg, kp[::-1], kv[::-1], r, ref)
        swap_gap = max(swap_gap, float(np.abs(got - swapped).max()))
    assert swap_gap > 1e-6


def test_the_pid_gives_pid_steps_torques_bit_for_bit() -> None:
    # The controller's float law against the numpy reference on the same readings; a task
    # that moves, so that the integrator and the error rates change on every tick. The
    # swing asks at most about 1 Nm, so the limit is lowered for some ticks to saturate
    # (the anti-windup's branch runs too); the gains are assigned to the controller.
    study = Pid().gains
    gains = PidGains.make(STUDY_KP, study.ki, STUDY_KV, 0.4, anti_windup=study.anti_windup)
    _, _, task, readings, torques = _replayed("pid", "swing", 400, gains)
    state = PidState.zero()
    moved = 0.0
    saturated = 0
    for r, tau in zip(readings, torques, strict=True):
        ref = task.joint_reference(r.t_s, task.reference(r.t_s).foot)
        out = pid_step(gains, state, ref.position - r.q, ref.velocity - r.v, r.dt_s)
        state = out.state
        np.testing.assert_array_equal(tau, out.output)
        moved = max(moved, float(np.abs(state.integral).max()))
        saturated += int(out.saturated.any())
    assert moved > 0.0
    assert 10 < saturated < len(readings) - 10


def test_the_torque_loops_commands_are_its_setpoints_counts() -> None:
    params, _, _, readings, torques = _replayed("hybrid", "scrape", 1600)
    fast, records = TorqueLoop(params), TorqueLoop(params)
    scale = np.array([20.0, 40.0])  # beyond the spring's reach on some ticks: saturated too
    for r, tau in zip(readings, torques, strict=True):
        for t in (tau, tau * scale):
            hip, knee = fast.commands(tuple(t.tolist()), tuple(r.q.tolist()))
            rec_hip, rec_knee = records.setpoints(t, r.q)
            assert (hip.position, knee.position) == (rec_hip.counts, rec_knee.counts)
    assert fast.saturations == records.saturations > 0
