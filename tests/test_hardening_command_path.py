"""A property test over the whole command path, browser websocket message to datagram: NaN,
infinities, huge and wrong-typed values are refused and send nothing; every COMMAND that
reaches the board is within the board's limits and the actuator's rate bound.

One real console and one real emulator serve all examples; the board's receive path is
wrapped (not replaced) to keep a copy of every datagram it gets, with its arrival time.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from console.setpoints import BURST_COUNTS, MAX_PWM, MAX_ROTOR_COUNTS_PER_S, MAX_TORQUE_NM
from drivers.messages import Command, Fault
from drivers.protocol import decode
from tests.console_harness import WsClient, running_console

WRONG = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=1),
)
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
)


def _fields(base: int) -> st.SearchStrategy[dict[str, Any]]:
    """Command fields: all plausible (near ``base``), or any mix with hostile ones."""
    mode = st.sampled_from(["POSITION", "TORQUE", "PWM", "IDLE"])
    near = st.integers(min_value=base - 200_000, max_value=base + 200_000)
    torque = st.floats(-60.0, 60.0)
    pwm = st.integers(-9_000, 9_000)
    plausible = st.fixed_dictionaries(
        {"mode": mode, "position": near}, optional={"torque_nm": torque, "pwm_offset": pwm}
    )
    hostile = st.fixed_dictionaries(
        {"mode": st.one_of(mode, WRONG), "position": st.one_of(near, NUMBERS, WRONG)},
        optional={
            "torque_nm": st.one_of(torque, NUMBERS, WRONG),
            "pwm_offset": st.one_of(pwm, NUMBERS, WRONG),
        },
    )
    return st.one_of(plausible, hostile)


def test_every_emitted_setpoint_is_within_limits_and_rate(tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, emu):
        fw = emu.firmware("Bench")
        received: list[tuple[float, int, Command]] = []
        lock = threading.Lock()
        real_receive = emu.emulator.receive

        def spy(board: int, data: bytes, addr: tuple[str, int]) -> None:
            try:
                packet = decode(data, from_board=False)
            except Exception:
                packet = None
            if packet is not None and isinstance(packet.message, Command):
                with lock:
                    received.append((time.monotonic(), packet.seq, packet.message))
            real_receive(board, data, addr)

        emu.emulator.receive = spy  # type: ignore[method-assign]
        # A long watchdog: the console's heartbeats (every 20 ms) must not be what trips the
        # board on a busy machine; the refused input is what is under test.
        fw.config = replace(fw.config, watchdog_ms=2000)
        ws = WsClient(server)
        assert ws.request("take_control")["ok"]
        assert ws.request("move", board="Bench")["ok"]
        base = fw.loop.position
        config = fw.config
        refused = accepted = last_seq = 0
        reasons: list[str] = []

        @settings(
            max_examples=300,
            deadline=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        )
        @given(_fields(base))
        def one(fields: dict[str, Any]) -> None:
            nonlocal refused, accepted, last_seq
            ws._next_id += 1
            rid = ws._next_id
            # allow_nan: the JSON a hostile page can send includes NaN and Infinity tokens.
            text = json.dumps({"type": "command", "board": "Bench", "id": rid, **fields})
            ws.send_raw(text)
            reply = ws.wait(lambda m: m["type"] == "reply" and m["id"] == rid)
            if not reply["ok"]:
                refused += 1
                time.sleep(0.005)  # a datagram would be on its way by now
                with lock:
                    # Nothing newer than the last accepted command ever reached the board.
                    assert all(seq <= last_seq for _, seq, _ in received), (fields, reply)
                assert reply["error"]["message"]  # says what was wrong
                reasons.append(reply["error"]["message"][:60])
                return
            accepted += 1
            last_seq = reply["result"]["seq"]
            for v in fields.values():
                assert not (isinstance(v, float) and not math.isfinite(v)), fields

        one()
        time.sleep(0.1)  # the last datagrams land
        assert refused > 50 and accepted > 50, (refused, accepted, reasons[:40])
        with lock:
            commands = list(received)
        assert commands
        # The rate bound, replayed on arrival times: the setpoint never outruns top speed by
        # more than the burst allowance (each step granted 20 ms of arrival jitter).
        previous: tuple[float, int] | None = None
        budget = float(BURST_COUNTS)
        for at, _, cmd in commands:
            assert config.min_position <= cmd.position <= config.max_position
            assert math.isfinite(cmd.torque_nm) and abs(cmd.torque_nm) <= MAX_TORQUE_NM
            assert abs(cmd.pwm_offset) <= MAX_PWM
            if cmd.mode == 1:  # POSITION
                if previous is not None:
                    refill = MAX_ROTOR_COUNTS_PER_S * (at - previous[0] + 0.02)
                    budget = min(BURST_COUNTS, budget + refill) - abs(cmd.position - previous[1])
                    assert budget >= 0, (cmd, budget)
                previous = (at, cmd.position)
        # Nothing refused stopped the board or starved its watchdog (steps the board took may
        # still trip a stall or overcurrent of its own: that is the board doing its job).
        assert not fw.faults & (Fault.WATCHDOG | Fault.EMERGENCY_STOP), fw.faults
