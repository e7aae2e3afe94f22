"""The wire codec: every message round-trips, every malformed datagram is refused with a reason."""

from __future__ import annotations

import math
import random
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import protocol
from drivers.counters import Arrival, SequenceTracker
from drivers.errors import ProtocolError, ProtocolReason
from drivers.messages import (
    CONFIG_LIMITS,
    REQUEST_KINDS,
    Ack,
    BoardConfig,
    BoardInfo,
    Command,
    ConfigReport,
    ConfigRequest,
    ConfigWrite,
    ErrorCode,
    Fault,
    Heartbeat,
    InputMode,
    MotorState,
    MsgType,
    Packet,
    Request,
    Telemetry,
)

i32 = st.integers(-(2**31), 2**31 - 1)
u32 = st.integers(0, 2**32 - 1)
u16 = st.integers(0, 2**16 - 1)
u8 = st.integers(0, 255)
i16 = st.integers(-(2**15), 2**15 - 1)
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
modes = st.sampled_from([int(m) for m in InputMode])

telemetry = st.builds(
    Telemetry,
    position=i32,
    velocity=i32,
    torque_mnm=i32,
    pid_output=i32,
    pid_error=i32,
    current_ma=i32,
    temp_c=f32,
    v_supply_mv=i32,
    faults=st.integers(0, 0x7F),
    analog_a=u16,
    analog_b=u16,
    deflection=i32,
    quick_speed=i32,
    motor_state=st.builds(
        lambda mode, bits: mode | bits,
        modes,
        st.sampled_from([0, int(MotorState.ARMED | MotorState.BRIDGE_ON), 0xF00]),
    ),
    real_current_ma=i32,
    relative_pos=i32,
    target_pos=i32,
    temp_targ_pos=i32,
    req_targ_pos=i32,
    twin_pos=i32,
    pwm=i16,
    last_cmd_seq=u32,
    rx_malformed=u32,
    rx_stale=u32,
)
configs = st.builds(
    BoardConfig,
    enable_bcast=u8,
    input_mode=u8,
    bcast_period=u16,
    current_limit_ma=u32,
    absolute_zero=i32,
    min_position=i32,
    max_position=i32,
    pos_p_gain=i32,
    pos_i_gain=i32,
    pos_d_gain=i32,
    pwm_offset=i16,
    desired_position=i32,
    watchdog_ms=u16,
    sine_amplitude=i32,
    sine_period_ms=u32,
    overtemp_c=u8,
    overvoltage_mv=u32,
    stall_ms=u16,
)
messages = st.one_of(
    telemetry,
    st.builds(ConfigReport, u32, configs),
    st.builds(ConfigWrite, u32, configs),
    st.builds(ConfigRequest, u32),
    st.builds(Ack, u32, u8, u8, u8),
    st.builds(Command, modes, i32, f32, i16),
    st.builds(Request, st.sampled_from(sorted(REQUEST_KINDS)), u32),
    st.just(Heartbeat()),
    st.builds(
        BoardInfo,
        u32,
        st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=16),
        u16,
        u32,
    ),
)
packets = st.builds(Packet, u8, u32, st.integers(0, 2**64 - 1), messages)


@settings(max_examples=2000, deadline=None)
@given(packets)
def test_every_message_encodes_and_decodes_to_itself(packet: Packet) -> None:
    data = protocol.encode(packet)
    decoded = protocol.decode(data)
    if isinstance(packet.message, (Command, Telemetry)):
        # float32 on the wire: compare after the same rounding.
        assert protocol.encode(decoded) == data
    else:
        assert decoded == packet
    assert (
        len(data)
        == protocol.OVERHEAD + protocol._PAYLOAD_SIZE[protocol.message_type(packet.message)]
    )


def _valid(message: object = None) -> bytes:
    return protocol.encode(
        Packet(1, 7, 123, message if message is not None else Request(MsgType.MOVE, 5))
    )


def _reseal(body: bytes) -> bytes:
    """Recompute the CRC so that a test reaches the checks behind it."""
    return body + struct.pack("<I", zlib.crc32(body))


def test_truncated_datagrams_are_refused() -> None:
    data = _valid(ConfigWrite(1, BoardConfig()))
    for n in range(len(data)):
        with pytest.raises(ProtocolError) as err:
            protocol.decode(data[:n])
        assert err.value.reason in (ProtocolReason.TOO_SHORT, ProtocolReason.BAD_LENGTH)


@pytest.mark.parametrize(
    ("offset", "value", "reason"),
    [
        (0, b"XM", ProtocolReason.BAD_MAGIC),
        (2, b"\x02", ProtocolReason.BAD_VERSION),
        (3, b"\x7f", ProtocolReason.UNKNOWN_TYPE),
        (5, b"\x01", ProtocolReason.BAD_FLAGS),
    ],
)
def test_header_violations_name_the_rule(offset: int, value: bytes, reason: ProtocolReason) -> None:
    data = bytearray(_valid())
    data[offset : offset + len(value)] = value
    with pytest.raises(ProtocolError) as err:
        protocol.decode(_reseal(bytes(data[:-4])))
    assert err.value.reason is reason


def test_every_flipped_bit_is_caught() -> None:
    data = _valid(Command(InputMode.POSITION, 1000, 0.5, 0))
    for bit in range(len(data) * 8):
        mutated = bytearray(data)
        mutated[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ProtocolError):
            protocol.decode(bytes(mutated))


def test_wrong_length_for_type_is_refused_even_with_a_good_crc() -> None:
    body = bytearray(_valid()[:-4]) + b"\0\0"
    struct.pack_into("<H", body, 6, len(body) - protocol.HEADER.size)
    with pytest.raises(ProtocolError) as err:
        protocol.decode(_reseal(bytes(body)))
    assert err.value.reason is ProtocolReason.BAD_LENGTH


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_are_refused_on_both_sides(bad: float) -> None:
    with pytest.raises(ProtocolError):
        protocol.encode(Packet(1, 1, 1, Command(InputMode.TORQUE, 0, bad, 0)))
    body = bytearray(_valid(Command(InputMode.TORQUE, 0, 1.0, 0))[:-4])
    struct.pack_into("<f", body, protocol.HEADER.size + 8, bad)
    with pytest.raises(ProtocolError) as err:
        protocol.decode(_reseal(bytes(body)))
    assert err.value.reason is ProtocolReason.BAD_VALUE


def test_undefined_fault_bits_and_modes_are_refused() -> None:
    base = Telemetry(*([0] * 6), 20.0, *([0] * 17))
    protocol.decode(protocol.encode(Packet(1, 1, 1, base)))
    for patched in (
        Telemetry(*([0] * 6), 20.0, 0, 0x8000, *([0] * 15)),
        Telemetry(*([0] * 6), 20.0, 0, 0, 0, 0, 0, 0, 0x09, *([0] * 10)),
    ):
        with pytest.raises(ProtocolError) as err:
            protocol.decode(protocol.encode(Packet(1, 1, 1, patched)))
        assert err.value.reason is ProtocolReason.BAD_VALUE


def test_direction_is_checked_when_asked() -> None:
    host_msg = _valid()
    board_msg = _valid(Ack(1, MsgType.MOVE, ErrorCode.OK, 255))
    protocol.decode(host_msg, from_board=False)
    protocol.decode(board_msg, from_board=True)
    for data, from_board in ((host_msg, True), (board_msg, False)):
        with pytest.raises(ProtocolError) as err:
            protocol.decode(data, from_board=from_board)
        assert err.value.reason is ProtocolReason.WRONG_DIRECTION


def test_random_bytes_never_raise_anything_but_protocol_error() -> None:
    rng = random.Random(1)
    seeds = [_valid(m) for m in (ConfigWrite(3, BoardConfig()), Heartbeat(), Ack(1, 7, 0, 255))]
    rejected = 0
    for _ in range(20_000):
        if rng.random() < 0.5:
            data = rng.randbytes(rng.randrange(0, 200))
        else:
            data = bytearray(rng.choice(seeds))
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            data = bytes(data)
        try:
            protocol.decode(data)
        except ProtocolError:
            rejected += 1
    # A mutation that rewrites a byte with its own value leaves a valid datagram.
    assert rejected > 19_000


def test_config_validation_names_the_field_and_range() -> None:
    assert BoardConfig().validate()[0] == ErrorCode.OK
    for index, limit in enumerate(CONFIG_LIMITS):
        if limit.high >= 2**31 - 1:
            continue
        config = BoardConfig(**{limit.name: limit.high + 1})
        code, field, text = config.validate()
        assert code in (ErrorCode.OUT_OF_RANGE, ErrorCode.INCONSISTENT)
        if code == ErrorCode.OUT_OF_RANGE:
            assert field == limit.name and str(limit.high) in text
            assert Ack(1, MsgType.CONFIG_WRITE, code, index).field_name == limit.name
    code, field, _ = BoardConfig(min_position=10, max_position=0, desired_position=5).validate()
    assert (code, field) == (ErrorCode.INCONSISTENT, "min_position")


def test_seq_newer_wraps() -> None:
    assert protocol.seq_newer(1, 0)
    assert protocol.seq_newer(0, 2**32 - 1)
    assert not protocol.seq_newer(5, 5)
    assert not protocol.seq_newer(4, 5)


def test_sequence_tracker_counts_loss_duplicates_reorder_and_reset() -> None:
    new, late, dup = Arrival.NEW, Arrival.LATE, Arrival.DUPLICATE
    tracker = SequenceTracker()
    accepted = [tracker.accept(s) for s in (50_000, 50_001, 50_003, 50_003, 50_002, 50_004, 3)]
    assert accepted == [new, new, new, dup, late, new, new]
    assert tracker.duplicates == 1
    assert tracker.reordered == 1
    assert tracker.lost == 0  # 50_002 was late, not lost
    assert tracker.resets == 1  # 3 after 50_004: the board restarted
    assert tracker.accept(8) is new and tracker.lost == 4
    wrapping = SequenceTracker()
    assert [wrapping.accept(s) for s in (2**32 - 2, 2**32 - 1, 0, 1)] == [new] * 4
    assert wrapping.accept(2**32 - 1) is dup
    assert (wrapping.lost, wrapping.duplicates, wrapping.resets) == (0, 1, 0)


def test_sequence_tracker_takes_a_restarted_board_clock_for_a_reboot() -> None:
    new, late = Arrival.NEW, Arrival.LATE
    tracker = SequenceTracker()
    # The old board ran 4 s (4,000 frames); a late frame is a few ms behind on its clock.
    assert tracker.accept(4_000, 4_000_000) is new
    assert tracker.accept(3_998, 3_998_000) is late
    # The rebooted board numbers from 1 on a clock that restarted: not late, a reboot.
    assert tracker.accept(1, 1_000) is new
    assert tracker.resets == 1
    assert tracker.accept(2, 2_000) is new and tracker.lost == 0


def test_sequence_tracker_starts_afresh_after_a_silence() -> None:
    new, late = Arrival.NEW, Arrival.LATE
    tracker = SequenceTracker()
    assert tracker.accept(3_000, None, 10_000_000) is new
    assert tracker.accept(2_999, None, 10_000_100) is late  # reordered, moments later
    # 2 s of silence, then a board whose numbers restarted (and whose clock we cannot read).
    assert tracker.accept(40, None, 12_000_000) is new
    assert tracker.resets == 1
    assert tracker.accept(41, None, 12_001_000) is new and tracker.lost == 0


def test_fault_flags_cover_the_panel() -> None:
    names = {f.name for f in Fault if f.name}
    assert {"OVERCURRENT", "OVERTEMP", "OVERVOLTAGE", "MOTOR_STALL", "EMERGENCY_STOP"} <= names
