"""Why a held board tripped: the link's trace of host datagrams, the emulator loop's stalls,
the cause a soak gives each trip, and the bound on trips the link alone can cause."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import random
import socket
import sys
import time
from pathlib import Path

import pytest

from console.soak_trips import classify_trip, link_trip_bound, unanswered_expected
from drivers.client import BoardNetwork, ClientOptions
from drivers.errors import BoardTimeout
from drivers.messages import Command, Heartbeat, MsgType, Packet
from drivers.protocol import encode
from sim.errors import SimError
from sim.link import Carried, LinkSpec, LossyLink
from sim.link_process import LinkProcess
from sim.server import EmulatorServer, Stall
from tests.starve import hold_gil

SPEC = LinkSpec.parse("loss=5%,delay=20ms±10ms,dup=1%,reorder=1%")
MS = 1_000_000
TIMEOUT_NS = 100 * MS
_HB = int(MsgType.HEARTBEAT)


def _heartbeat(sent_ns: int, delay_ns: int | None, forward_late_ns: int = 0) -> Carried:
    """A holding heartbeat the host sent at ``sent_ns``, read by the link at once and planned
    ``delay_ns`` later (None: dropped), forwarded ``forward_late_ns`` after its plan."""
    due = None if delay_ns is None else sent_ns + delay_ns
    sent = 0 if due is None else due + forward_late_ns
    return Carried(_HB, sent_ns // MS, sent_ns // 1000, True, sent_ns, due, sent)


def _every_10ms(until_ns: int, dropped: range = range(0), late: int = 0) -> tuple[Carried, ...]:
    return tuple(
        _heartbeat(k * 10 * MS, None if k in dropped else 20 * MS, late)
        for k in range(until_ns // (10 * MS))
    )


def test_a_run_of_lost_heartbeats_is_the_links_doing() -> None:
    # Heartbeats every 10 ms from t = 0; the link drops those sent at 100..200 ms.
    trace = _every_10ms(400 * MS, dropped=range(10, 21))
    last_fed = 9 * 10 * MS + 20 * MS  # the one sent at 90 ms, arriving at 110 ms
    trip = last_fed + TIMEOUT_NS + MS
    found = classify_trip(trip, last_fed, TIMEOUT_NS, SPEC, trace, ())
    assert found.cause == "link"
    assert found.dropped >= 10 and found.host_gap_ms == pytest.approx(10.0)
    assert found.planned_gap_ms == pytest.approx(101.0)
    assert (found.emulator_stall_ms, found.emulator_overrun) == (0.0, False)


def test_a_host_that_went_quiet_is_the_hosts_doing() -> None:
    # The host sends every 10 ms but nothing between 100 and 250 ms; the link loses nothing.
    trace = tuple(c for c in _every_10ms(400 * MS) if not 100 * MS <= c.host_us * 1000 < 250 * MS)
    last_fed = 90 * MS + 20 * MS
    trip = last_fed + TIMEOUT_NS + MS
    found = classify_trip(trip, last_fed, TIMEOUT_NS, SPEC, trace, ())
    assert found.cause == "host"
    assert found.host_gap_ms > 100.0 and found.dropped == 0


def test_a_feed_planned_in_time_but_handled_late_is_starvation() -> None:
    # The link planned every heartbeat in time; the board tripped anyway (its loop or the
    # proxy thread stalled): an emulator stall overlaps the window.
    trace = _every_10ms(400 * MS, late=0)
    last_fed = 90 * MS + 20 * MS
    trip = last_fed + TIMEOUT_NS + MS
    stall = Stall(last_fed + 5 * MS, 120 * MS, True)
    found = classify_trip(trip, last_fed, TIMEOUT_NS, SPEC, trace, (stall,))
    assert found.cause == "starved"
    assert found.emulator_overrun and found.emulator_stall_ms == pytest.approx(120.0)


def test_the_bound_covers_a_simulated_link_and_ten_heartbeats_per_timeout_make_it_tiny() -> None:
    # A link bad enough to trip often: simulate heartbeats through it and count the trips.
    bad = LinkSpec(loss=0.4, delay_s=0.02, jitter_s=0.01, reorder=0.01)
    period, timeout, seconds = 0.02, 0.1, 2_000.0
    rng = random.Random(3)
    arrivals = []
    for k in range(round(seconds / period)):
        if rng.random() < bad.loss or rng.random() < bad.reorder:
            continue  # a reordered one arrives behind a newer one: it feeds nothing
        arrivals.append(k * period + rng.uniform(0.01, 0.03))
    arrivals.sort()
    simulated = sum(1 for a, b in itertools.pairwise(arrivals) if b - a > timeout)
    bound = link_trip_bound(bad, period, timeout, seconds)
    assert 20 < simulated <= bound < 5 * simulated
    # The soak's link: five heartbeats per timeout allowed about one trip in ten minutes;
    # ten per timeout (the driver's default) make one implausible.
    assert link_trip_bound(SPEC, 0.02, 0.1, 600.0) > 0.5
    assert link_trip_bound(SPEC, 0.01, 0.1, 600.0) < 1e-4


def test_the_link_traces_what_it_did_with_each_host_datagram() -> None:
    board = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board.bind(("127.0.0.1", 0))
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spec = LinkSpec(loss=0.3, delay_s=0.002, seed=5)
    try:
        with LossyLink(spec, [board.getsockname()], trace=100) as link:
            for seq in range(1, 41):
                message = Heartbeat(hold=True) if seq % 2 else Command(1, seq, 0.0, 0)
                packet = Packet(0, seq, time.monotonic_ns() // 1000, message)
                host.sendto(encode(packet), link.endpoints[0])
            time.sleep(0.3)
            trace = link.trace()
    finally:
        board.close()
        host.close()
    assert [c.seq for c in trace] == list(range(1, 41))
    assert all(c.hold == (c.kind == _HB) for c in trace)
    assert all(c.host_us * 1000 <= c.read_ns for c in trace)
    dropped = [c for c in trace if c.due_ns is None]
    carried = [c for c in trace if c.due_ns is not None]
    assert dropped and carried
    assert all(c.sent_ns == 0 for c in dropped)
    assert all(c.due_ns is not None and c.sent_ns >= c.due_ns - MS for c in carried)


def test_the_link_in_its_own_process_traces_blacks_out_and_counts() -> None:
    # The soak's link: a child process answering requests on its stdin.
    board = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board.bind(("127.0.0.1", 0))
    board.settimeout(2.0)
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spec = LinkSpec(loss=0.3, delay_s=0.002, seed=5)

    def send(seqs: range) -> None:
        for seq in seqs:
            packet = Packet(0, seq, time.monotonic_ns() // 1000, Heartbeat(hold=True))
            host.sendto(encode(packet), link.endpoints[0])

    try:
        with LinkProcess(spec, [board.getsockname()], trace=100) as link:
            send(range(1, 21))
            time.sleep(0.3)
            middle = time.monotonic_ns()
            link.blackout(True)  # in force once it returns
            send(range(21, 31))
            time.sleep(0.1)
            link.blackout(False)
            send(range(31, 41))
            time.sleep(0.3)
            trace, recent = link.trace(), link.trace(since_ns=middle)
            counters = link.counters()
            with pytest.raises(SimError, match="allowed: blackout"):
                link.request("blackout", on="yes")
            # A refused request changed nothing: no blackout, the link still carries.
            send(range(41, 51))
            time.sleep(0.3)
            after, counters_after = link.trace(), link.counters()
            forwarded = 0
            with contextlib.suppress(TimeoutError):
                while board.recv(4096):
                    forwarded += 1
                    board.settimeout(0.2)
    finally:
        board.close()
        host.close()
    assert [c.seq for c in trace] == list(range(1, 41))
    # From the middle on, and the one datagram read last before it.
    assert [c.seq for c in recent] == list(range(20, 41))
    assert recent[0].read_ns < middle <= recent[1].read_ns
    blacked = [c for c in trace if 21 <= c.seq <= 30]
    assert all(c.due_ns is None and c.sent_ns == 0 for c in blacked)
    assert counters["to_board"]["received"] == 40
    assert counters["to_board"]["blacked_out"] == 10
    carried = [c for c in trace if c.due_ns is not None]
    assert len(carried) == 30 - counters["to_board"]["dropped"] > 0
    assert all(c.sent_ns >= c.due_ns for c in carried if c.due_ns is not None)
    assert after[:40] == trace and [c.seq for c in after[40:]] == list(range(41, 51))
    carried_after = [c for c in after[40:] if c.due_ns is not None]
    assert counters_after["to_board"]["blacked_out"] == 10 and carried_after
    assert forwarded == len(carried) + len(carried_after)


def test_a_dead_link_child_is_told_from_a_silent_one() -> None:
    board = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board.bind(("127.0.0.1", 0))
    try:
        with LinkProcess(LinkSpec(), [board.getsockname()]) as link:
            assert link._child is not None
            link._child.proc.kill()
            with pytest.raises(SimError, match=r"ended before it answered 'counters'.*status -9"):
                link.counters()
            with pytest.raises(SimError, match="not running"):
                link.counters()
    finally:
        board.close()


@pytest.mark.parametrize("answer", ["oops", "[1, 2]"])
def test_a_reply_that_is_not_a_json_object_is_a_sim_error(answer: str) -> None:
    # A child that announces itself as the link does, then answers every request wrongly.
    code = "import json, sys\n"
    code += "print(json.dumps({'endpoints': [['127.0.0.1', 9]]}), flush=True)\n"
    code += f"for line in sys.stdin: print({answer!r}, flush=True)"
    link = LinkProcess(LinkSpec(), [("127.0.0.1", 9)])
    link._cmd = [sys.executable, "-c", code]
    with link, pytest.raises(SimError, match=r"answered 'counters' with .*not a JSON object"):
        link.counters()


def test_the_emulator_records_a_stall_when_its_loop_is_starved(tmp_path: Path) -> None:
    with EmulatorServer("bench", port=0, physics_hz=1000, flash_dir=tmp_path) as server:
        time.sleep(0.2)
        before = len(server.stalls())
        started, _ = hold_gil(80.0)
        time.sleep(0.2)
        stalls = server.stalls()[before:]
    assert any(s.late_ns > 50 * MS and s.overrun for s in stalls), stalls
    assert all(s.deadline_ns >= started - 10 * MS for s in stalls)


def test_one_overlong_step_is_a_stall_too(tmp_path: Path) -> None:
    # One step that runs 80 ms (a slow plant call, a page fault): no step starts late, as
    # the loop resyncs, yet it was starved, and a watchdog trip in it comes late.
    with EmulatorServer("bench", port=0, physics_hz=1000, flash_dir=tmp_path) as server:
        time.sleep(0.2)
        before = len(server.stalls())
        step = server.emulator.step
        slowed: list[int] = []

        def slow_step() -> None:
            step()
            if not slowed:
                slowed.append(time.monotonic_ns())
                time.sleep(0.08)

        server.emulator.step = slow_step  # type: ignore[method-assign]
        time.sleep(0.3)
        stalls = server.stalls()[before:]
    assert slowed
    long = [s for s in stalls if s.overrun and s.late_ns >= 75 * MS]
    assert long and long[0].deadline_ns <= slowed[0] <= long[0].end_ns, stalls


async def test_unanswered_expected_is_what_the_real_client_sees_through_the_link(
    tmp_path: Path,
) -> None:
    """The driver's tries against the emulator through a link losing 30 % each way: the share
    of requests none of whose two tries got its answer is the formula's (0.51^2 = 0.26). The
    tries' timeouts are long beside the link's 1 ms, so that a loaded machine's stalls do
    not make more."""
    spec = LinkSpec(loss=0.3, delay_s=0.001, seed=3)
    tries, requests = 2, 400
    options = ClientOptions(request_timeout_s=0.2, retries=tries - 1, backlog_wait_s=0.5)
    with (
        EmulatorServer("bench", port=0, flash_dir=tmp_path) as server,
        LossyLink(spec, [(h, p) for _, h, p in server.endpoints]) as link,
    ):
        async with await BoardNetwork.open("127.0.0.1") as network:
            client = network.board(*link.endpoints[0], name="Bench", options=options)
            client.start()

            async def ask() -> bool:
                try:
                    await client.request_info()
                except BoardTimeout:
                    return False
                return True

            # 100 in flight at a time, each its own request id: well within the sockets'
            # buffers, which a burst of all of them could overflow on a loaded machine.
            answered = []
            for _ in range(requests // 100):
                answered += await asyncio.gather(*(ask() for _ in range(100)))
            counters = client.counters()
    unanswered = answered.count(False)
    expected = unanswered_expected(spec, tries, options.request_timeout_s, requests)
    assert expected == pytest.approx(requests * 0.51**2)
    assert counters.timeouts == unanswered
    # Binomial spread: 104 +- 8.8; four standard deviations either way.
    sd = math.sqrt(expected * (1 - expected / requests))
    assert abs(unanswered - expected) < 4 * sd, (unanswered, expected)


@pytest.mark.parametrize(
    "spec",
    [
        LinkSpec(loss=0.1, delay_s=0.012, jitter_s=0.008, reorder=0.1, corrupt=0.05),
        # A jitter above the delay: the link clips a share of the delays at 0.
        LinkSpec(loss=0.1, delay_s=0.004, jitter_s=0.02, reorder=0.1, corrupt=0.05),
    ],
)
def test_unanswered_expected_counts_answers_too_late_for_the_wait(spec: LinkSpec) -> None:
    """Against a simulation of the link's own draws (loss, corruption, max(0, delay +-
    jitter), the reordered ones held back) and the driver's schedule (try k at k timeouts,
    every answer in time until the last try's timeout): round trips near the timeout leave
    requests unanswered that no datagram lost."""
    tries, timeout_s, requests = 3, 0.02, 40_000
    rng = random.Random(7)
    extra = spec.delay_s + 2 * spec.jitter_s + 1e-3

    def one_way() -> float | None:
        if rng.random() < spec.loss or rng.random() < spec.corrupt:
            return None
        delay = max(0.0, spec.delay_s + rng.uniform(-spec.jitter_s, spec.jitter_s))
        return delay + (extra if rng.random() < spec.reorder else 0.0)

    unanswered = 0
    for _ in range(requests):
        answered = False
        for k in range(tries):
            there, back = one_way(), one_way()
            if there is not None and back is not None and there + back <= (tries - k) * timeout_s:
                answered = True
        unanswered += not answered
    expected = unanswered_expected(spec, tries, timeout_s, requests)
    sd = math.sqrt(expected * (1 - expected / requests))
    assert abs(unanswered - expected) < 4 * sd, (unanswered, expected)
    # Losses alone would leave far fewer: the late answers are most of them here.
    lost_only = requests * (1 - ((1 - spec.loss) * (1 - spec.corrupt)) ** 2) ** tries
    assert expected > 2 * lost_only


def test_the_soak_link_leaves_about_one_request_in_ten_thousand_unanswered() -> None:
    """The soak's link and the console's tries (4 of 100 ms)."""
    soak = LinkSpec.parse("loss=5%,delay=20ms±10ms,dup=1%,reorder=1%")
    assert 5e-5 < unanswered_expected(soak, 4, 0.1, 1) < 2e-4
