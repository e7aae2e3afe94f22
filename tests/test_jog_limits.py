"""The jog range of a board (``jog_limits``) and the lease rules of ``JogLimiter``, by example."""

from __future__ import annotations

from dataclasses import replace
from types import MappingProxyType

import pytest

from backend.observer import ObserverParams
from console.jog import (
    JOG_JOINT_RATE_RAD_S,
    LEASE_TIMEOUT_S,
    JogError,
    JogInput,
    JogLimiter,
    JogLimits,
    jog_limits,
)
from drivers.messages import COUNTS_PER_RAD, BoardConfig


def test_range_is_the_board_window_within_the_link_limits() -> None:
    params = ObserverParams()  # the seed's panel: G1 17, G2 -1, q_l in [-1.8, 0.1] rad
    lim = jog_limits(BoardConfig(), params)
    # q_r = 17 (q_e + q_l): the link's 0.1 rad is 1.7 rad of rotor; -1.8 rad is beyond
    # the board's own -3,000,000 counts, which wins.
    assert (lim.low_counts, lim.high_counts) == (-3_000_000, 170_000)
    assert lim.rate_counts_s == pytest.approx(17 * JOG_JOINT_RATE_RAD_S * COUNTS_PER_RAD)
    # A spring deflected by 0.01 rad moves the rotor's end by 17 x 0.01 rad.
    assert jog_limits(BoardConfig(), params, q_e=0.01).high_counts == 187_000
    narrow = replace(BoardConfig(), min_position=-1000, max_position=1000)
    assert (jog_limits(narrow, params).low_counts, jog_limits(narrow, params).high_counts) == (
        -1000,
        1000,
    )


def test_the_link_at_a_limit_blocks_motion_further_out() -> None:
    params = ObserverParams()
    assert jog_limits(BoardConfig(), params, q_l=0.0).may_raise
    at_top = jog_limits(BoardConfig(), params, q_l=0.1)
    assert not at_top.may_raise and at_top.may_lower
    at_bottom = jog_limits(BoardConfig(), params, q_l=-1.9)
    assert at_bottom.may_raise and not at_bottom.may_lower
    # With the rotor turning the other way (G2 +1), raising the position lowers the link.
    flipped = jog_limits(BoardConfig(), replace(params, g2_reduction=1.0), q_l=0.1)
    assert flipped.may_raise and not flipped.may_lower
    with pytest.raises(JogError) as refused:
        jog_limits(None, params)
    assert refused.value.code == "NO_CONFIG"
    empty = replace(BoardConfig(), min_position=500_000, max_position=600_000)
    with pytest.raises(JogError) as refused:
        jog_limits(empty, params)
    assert refused.value.code == "NO_JOG_RANGE"


def press(lease: int, stick: float, at: float, deadman: bool = True) -> JogInput:
    return JogInput("s-1", lease, deadman, MappingProxyType({"Hip": stick}), at)


def test_a_lease_starts_at_the_measured_position_and_holds_when_released() -> None:
    jog, lim = JogLimiter(), {"Hip": JogLimits(-10_000, 10_000, 1000.0)}
    jog.accept(press(1, 1.0, 0.0))
    assert jog.step(0.02, {"Hip": 500}, lim).setpoints == {"Hip": 520}
    assert jog.step(0.04, {"Hip": 9999}, lim).setpoints == {"Hip": 540}  # its own, not measured
    jog.accept(press(1, 1.0, 0.04, deadman=False))
    assert jog.step(0.06, {"Hip": 540}, lim).setpoints == {}
    assert jog.last_ended == "released"
    with pytest.raises(JogError) as ended:
        jog.accept(press(1, 1.0, 0.07))
    assert ended.value.code == "JOG_ENDED" and "released" in str(ended.value)
    # A fresh press starts from where the board is now.
    jog.accept(press(2, -1.0, 0.08))
    assert jog.step(0.10, {"Hip": 530}, lim).setpoints == {"Hip": 510}


def test_silence_expires_the_lease_and_a_stalled_step_never_leaps() -> None:
    jog, lim = JogLimiter(), {"Hip": JogLimits(-10_000, 10_000, 1000.0)}
    jog.accept(press(1, 1.0, 0.0))
    # A step 0.2 s late moves at most two periods' worth (40 counts), not 200.
    assert jog.step(0.2, {"Hip": 0}, lim).setpoints == {"Hip": 40}
    step = jog.step(LEASE_TIMEOUT_S + 0.01, {"Hip": 0}, lim)
    assert step.setpoints == {} and step.ended is not None and "expired" in step.ended
    assert jog.active_lease is None
