"""The broadcast's packed fast path writes exactly what the codec writes, or refuses the same."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.messages import Packet, Telemetry
from drivers.protocol import TELEMETRY, U32, decode, encode
from sim.emulator import Emulator
from sim.headless import arm_boards
from sim.telemetry_packer import pack_telemetry

_RANGES = {"i": 2**31, "h": 2**15, "H": 2**16, "I": 2**32}
_CODES = TELEMETRY.format.lstrip("<")


def _field(code: str) -> st.SearchStrategy[int | float]:
    if code == "f":
        return st.floats(allow_nan=True, allow_infinity=True, width=32)
    half = _RANGES[code]
    low, high = (-half, half - 1) if code in "ih" else (0, half - 1)
    # Mostly in range, sometimes just outside it (the codec refuses those).
    return st.one_of(st.integers(low, high), st.sampled_from([low - 1, high + 1]))


_VALUES = st.tuples(*(_field(code) for code in _CODES))


@settings(max_examples=300, deadline=None)
@given(
    board_id=st.integers(0, 255),
    seq=st.integers(0, U32),
    stamp=st.integers(0, 2**63),
    values=_VALUES,
)
def test_packed_frames_equal_the_codec_or_are_refused_alike(
    board_id: int, seq: int, stamp: int, values: tuple[int | float, ...]
) -> None:
    packed = pack_telemetry(board_id, seq, stamp, values)
    try:
        expected = encode(Packet(board_id, seq, stamp, Telemetry(*values)))
    except ProtocolError:
        assert packed is None
        return
    assert packed == expected


def test_an_emulated_board_broadcasts_what_its_telemetry_encodes_to() -> None:
    # The frames a robot board broadcasts are the codec's encoding of its telemetry() then.
    emulator = Emulator("stand")
    arm_boards(emulator)
    for name in emulator.names:
        emulator.outbox(name)
    checked = 0
    for _ in range(4):
        emulator.step()
        for k, name in enumerate(emulator.names):
            sent = emulator.outbox(name)
            frame = emulator.firmwares[k].telemetry()
            for data, _addr in sent:
                packet = decode(data, from_board=True)
                assert data == encode(
                    Packet(packet.board_id, packet.seq, packet.timestamp_us, frame)
                )
                checked += 1
    assert checked == 4  # both boards, every other step at the default 1 kHz
    assert len(fields(Telemetry)) == len(_CODES)
    assert not math.isnan(frame.temp_c) and frame.armed


def test_a_non_finite_temperature_is_refused() -> None:
    values = [0] * len(_CODES)
    values[6] = math.inf
    assert pack_telemetry(1, 1, 1, tuple(values)) is None
    with pytest.raises(ProtocolError):
        encode(Packet(1, 1, 1, Telemetry(*values)))
