"""Properties of the jog path (console/jog.py) under any sequence of inputs.

Inputs: jog messages from one or two sessions with random lease numbers, deadman toggles,
sticks that are NaN, infinite, huge or ordinary, bursts (no time between messages), timing
gaps longer than the lease, explicit ends (STOP, loss of control), and steps at random
times. Whatever comes: every setpoint lies in the range, moves no faster than the rate
allows for the time since the previous one, and no lease ever sends after it ended.
"""

from __future__ import annotations

import math
from types import MappingProxyType

from hypothesis import given, settings
from hypothesis import strategies as st

from console.jog import LEASE_TIMEOUT_S, MAX_STEP_S, JogError, JogInput, JogLimiter, JogLimits

BOARDS = ("Hip", "Knee")
sticks = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1.5, 1.5),
    st.floats(-1.0, 1.0),
    st.sampled_from([-1.0, 0.0, 1.0, 1e300, -1e300, math.nan, math.inf]),
)
axes = st.dictionaries(st.sampled_from(BOARDS), sticks, max_size=2)
message = st.tuples(
    st.just("jog"),
    st.sampled_from(["s-a", "s-a", "s-a", "s-b"]),  # mostly the operator, sometimes another
    st.integers(-2, 12),  # lease numbers: reused, stale, out of range, fresh
    st.booleans(),
    axes,
)
gap = st.tuples(
    st.just("wait"),
    st.one_of(st.just(0.0), st.floats(0.0, 0.05), st.floats(0.2, 3.0)),  # burst, tick, gap
)
step = st.tuples(st.just("step"))
end = st.tuples(st.just("end"), st.sampled_from([None, ("Hip",), ("Knee",)]))
events = st.lists(st.one_of(message, gap, step, step, step, end), min_size=1, max_size=80)
limits = st.builds(
    lambda low, span, rate, up, down: JogLimits(low, low + span, rate, up, down),
    st.integers(-3_000_000, 2_000_000), st.integers(1, 4_000_000), st.floats(1.0, 2e6),
    st.booleans(), st.booleans(),
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(events, st.lists(limits, min_size=2, max_size=2), st.data())
def test_any_input_sequence_stays_in_range_and_rate(
    script: list[tuple[object, ...]], lims: list[JogLimits], data: st.DataObject
) -> None:
    bounds = dict(zip(BOARDS, lims, strict=True))
    here = {b: data.draw(st.integers(lim.low_counts, lim.high_counts)) for b, lim in bounds.items()}
    jog = JogLimiter()
    now = 0.0
    ended: set[tuple[str, int]] = set()
    renewed: dict[tuple[str, int], float] = {}
    last: dict[tuple[str, int], dict[str, int]] = {}
    stepped: dict[tuple[str, int], float] = {}  # when each lease last stepped (or started)

    def active() -> tuple[str, int] | None:
        lease, session = jog.active_lease, jog.active_session
        return None if lease is None or session is None else (session, lease)

    for event in script:
        before = active()
        if event[0] == "wait":
            now += float(event[1])  # type: ignore[arg-type]
        elif event[0] == "end":
            jog.end("stop", event[1])  # type: ignore[arg-type]
        elif event[0] == "jog":
            _, session, lease, deadman, sticks_ = event
            inp = JogInput(
                str(session),
                int(lease),
                bool(deadman),
                MappingProxyType(dict(sticks_)),
                now,  # type: ignore[call-overload]
            )
            try:
                jog.accept(inp)
            except JogError:
                assert active() == before  # a refusal changes nothing
                continue
            if deadman:
                renewed[(str(session), int(lease))] = now  # type: ignore[call-overload]
        else:
            result = jog.step(now, here, bounds)
            if result.setpoints:
                key = active()
                assert key is not None and key[1] == result.lease
                assert key not in ended, "a lease sent setpoints after it ended"
                assert now - renewed[key] <= LEASE_TIMEOUT_S, "sent on an expired lease"
                for board, sp in result.setpoints.items():
                    lim = bounds[board]
                    assert lim.low_counts <= sp <= lim.high_counts
                    prev = last.setdefault(key, {}).get(board, here[board])
                    allowed = lim.rate_counts_s * min(max(now - stepped[key], 0.0), MAX_STEP_S)
                    assert abs(sp - prev) <= allowed + 1.0, (sp, prev, allowed)
                    assert lim.may_raise or sp <= prev + 0.5  # blocked at the link's limit
                    assert lim.may_lower or sp >= prev - 0.5
                    last[key][board] = sp
            key = active()
            if key is not None:
                stepped[key] = max(now, stepped[key])
        after = active()
        if before is not None and after != before:
            ended.add(before)
        if after is not None and after != before:
            stepped[after] = now  # a lease starts its clock when it is accepted
        assert after is None or after not in ended, "an ended lease came back"


@settings(max_examples=150, deadline=None)
@given(
    st.integers(-5_000_000, 5_000_000),
    limits,
    st.lists(st.tuples(sticks, st.floats(0.0, 0.1)), min_size=1, max_size=40),
)
def test_from_outside_the_range_it_only_moves_towards_it(
    start: int, lim: JogLimits, moves: list[tuple[float, float]]
) -> None:
    jog = JogLimiter()
    now, position = 0.0, float(start)
    for lease, (stick, dt) in enumerate(moves, start=1):
        try:
            jog.accept(JogInput("s", lease, True, MappingProxyType({"Hip": stick}), now))
        except JogError:
            continue
        now += dt
        sp = jog.step(now, {"Hip": round(position)}, {"Hip": lim}).setpoints["Hip"]
        distance_before = max(lim.low_counts - position, position - lim.high_counts, 0.0)
        distance_after = max(lim.low_counts - sp, sp - lim.high_counts, 0)
        assert distance_after <= distance_before + 0.5  # never further out (0.5: rounding)
        assert abs(sp - position) <= lim.rate_counts_s * min(dt, MAX_STEP_S) + 0.5
        position = float(sp)
