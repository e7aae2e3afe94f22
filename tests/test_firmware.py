"""Unit tests of the emulated board firmware: pure logic, a manual clock, no sockets, no MuJoCo."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from drivers.messages import (
    CONFIG_LIMITS,
    COUNTS_PER_RAD,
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
    Message,
    MotorState,
    MsgType,
    Packet,
    Request,
    Telemetry,
)
from drivers.protocol import decode, encode
from sim.actuator import ActuatorState
from sim.clock import ManualClock
from sim.control import FirmwareConstants
from sim.firmware import Address, Firmware
from sim.flash import FlashStore

DT = 0.0005
DT_NS = 500_000
HOST: Address = ("10.0.0.1", 5000)
OTHER: Address = ("10.0.0.2", 5000)
REST = ActuatorState(0.0, 0.0, 0.0, 0.0, 0.0, 25.0, 25.6)
FIELD = {lim.name: i for i, lim in enumerate(CONFIG_LIMITS)}
# The firmware's current sensor noise is seeded; none here, so numbers are exact.
QUIET = FirmwareConstants(current_noise_a=0.0)


class Board:
    """A firmware under test with a manual clock, a captured outbox and a still plant."""

    def __init__(self, flash: FlashStore | None = None, constants: FirmwareConstants = QUIET):
        self.clock = ManualClock()
        self.sent: list[tuple[bytes, Address]] = []
        self.fw = Firmware(
            "Test",
            3,
            dt_s=DT,
            clock=self.clock,
            send=lambda data, addr: self.sent.append((data, addr)),
            flash=flash,
            constants=constants,
        )
        self.state = REST
        self.fw.measure(self.state)
        self.seq: dict[Address, int] = {}

    def send(
        self, message: Message, addr: Address = HOST, *, seq: int | None = None, board: int = 0
    ) -> list[Message]:
        """Deliver a datagram; return the messages the board answered with (not telemetry)."""
        if seq is None:
            seq = self.seq.get(addr, 0) + 1
        self.seq[addr] = seq
        self.fw.receive(encode(Packet(board, seq, 0, message)), addr)
        return [m for m in self.take() if not isinstance(m, Telemetry)]

    def take(self) -> list[Message]:
        out = [decode(data, from_board=True).message for data, _ in self.sent]
        self.sent.clear()
        return out

    def ack(self, message: Message, addr: Address = HOST) -> Ack:
        (reply,) = self.send(message, addr)
        assert isinstance(reply, Ack)
        return reply

    def tick(self, n: int = 1, state: ActuatorState | None = None) -> float | None:
        """Run n control ticks on the same state; return the last voltage."""
        if state is not None:
            self.state = state
        voltage = None
        for _ in range(n):
            voltage = self.fw.tick(self.state)
            self.clock.advance(DT_NS)
        return voltage

    def configure(self, **fields: int) -> Ack:
        return self.ack(ConfigWrite(1, replace(self.fw.config, **fields)))

    def telemetry(self) -> Telemetry:
        return self.fw.telemetry()


def move(board: Board, addr: Address = HOST) -> Ack:
    return board.ack(Request(MsgType.MOVE, 9), addr)


# ------------------------------------------------------------------------ receive path
@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "too_short"),
        (b"\x00" * 40, "bad_magic"),
        (encode(Packet(0, 1, 0, Heartbeat()))[:-1] + b"\x00", "bad_checksum"),
        (encode(Packet(0, 1, 0, Ack(1, 2, 0, 255))), "wrong_direction"),
        (encode(Packet(7, 1, 0, Heartbeat())), "wrong_board"),
    ],
)
def test_malformed_datagrams_are_counted_and_change_nothing(data: bytes, reason: str) -> None:
    board = Board()
    before = board.fw.config
    board.fw.receive(data, HOST)
    counters = board.fw.counters()
    assert counters.rx_malformed == 1
    assert dict(counters.malformed_by_reason) == {reason: 1}
    assert board.sent == []
    assert board.fw.subscribers == ()
    assert board.fw.config == before
    assert board.telemetry().rx_malformed == 1


def test_own_board_id_and_zero_are_both_accepted() -> None:
    board = Board()
    (info,) = board.send(Request(MsgType.INFO_REQUEST, 5), board=3)
    assert info == BoardInfo(5, "Test", QUIET.firmware_version, COUNTS_PER_RAD)
    (report,) = board.send(ConfigRequest(6), board=0)
    assert report == ConfigReport(6, BoardConfig())
    assert board.fw.counters().rx_malformed == 0


def test_an_exception_while_handling_is_counted_not_raised() -> None:
    def broken(data: bytes, addr: Address) -> None:
        raise RuntimeError("cable cut")

    fw = Firmware("Test", 1, dt_s=DT, clock=ManualClock(), send=broken)
    fw.receive(encode(Packet(0, 1, 0, ConfigRequest(1))), HOST)
    counters = fw.counters()
    assert counters.handler_errors == 1
    assert "cable cut" in counters.last_handler_error


# ------------------------------------------------------------------------------ config
def test_config_write_applies_and_reads_back() -> None:
    board = Board()
    assert board.configure(pos_p_gain=123_456, bcast_period=4) == Ack(
        1, MsgType.CONFIG_WRITE, 0, 255
    )
    (report,) = board.send(ConfigRequest(77))
    assert isinstance(report, ConfigReport)
    assert report.request_id == 77
    assert report.config.pos_p_gain == 123_456


@pytest.mark.parametrize(
    ("fields", "code", "field"),
    [
        ({"current_limit_ma": 50_000}, ErrorCode.OUT_OF_RANGE, "current_limit_ma"),
        ({"bcast_period": 0}, ErrorCode.OUT_OF_RANGE, "bcast_period"),
        ({"min_position": 10, "max_position": 5}, ErrorCode.INCONSISTENT, "min_position"),
    ],
)
def test_refused_config_write_names_the_field_and_changes_nothing(
    fields: dict[str, int], code: ErrorCode, field: str
) -> None:
    board = Board()
    before = board.fw.config
    ack = board.configure(**fields)
    assert ack.status == code
    assert ack.field_index == FIELD[field]
    assert ack.field_name == field
    assert board.fw.config == before


def test_non_holder_cannot_reconfigure_an_armed_board() -> None:
    board = Board()
    assert move(board).status == ErrorCode.OK
    ack = board.ack(ConfigWrite(2, replace(board.fw.config, pos_p_gain=1)), OTHER)
    assert ack.status == ErrorCode.NOT_HOLDER
    assert board.fw.config.pos_p_gain == BoardConfig().pos_p_gain


# ------------------------------------------------------------------------------ arming
def test_move_arms_from_where_the_rotor_is() -> None:
    board = Board()
    board.configure(input_mode=InputMode.POSITION)
    board.tick(state=REST._replace(q_r_rad=1.234))
    assert move(board).status == ErrorCode.OK
    fw = board.fw
    assert fw.armed and fw.holder == HOST and fw.mode == InputMode.POSITION
    assert fw.req_target == 123_400
    voltage = board.tick()
    assert voltage == pytest.approx(0.0, abs=1e-9)
    state = board.telemetry().motor_state
    assert state & MotorState.ARMED and state & MotorState.HELD and state & MotorState.BRIDGE_ON


def test_a_resent_move_is_idempotent_and_a_new_one_restarts() -> None:
    board = Board()
    move(board)
    board.send(Command(InputMode.PWM, 0, 0.0, 2000))
    board.tick()
    assert move(board).status == ErrorCode.OK  # same request id: the ACK had been lost
    assert board.fw.mode == InputMode.PWM and board.fw.last_cmd_seq != 0
    assert board.ack(Request(MsgType.MOVE, 10)).status == ErrorCode.OK
    assert board.fw.mode == InputMode.IDLE and board.fw.last_cmd_seq == 0


def test_second_host_gets_not_holder_and_its_commands_are_ignored() -> None:
    board = Board()
    move(board)
    assert move(board, OTHER).status == ErrorCode.NOT_HOLDER
    board.send(Command(InputMode.PWM, 0, 0.0, 5000), OTHER)
    board.tick()
    assert board.fw.mode == InputMode.IDLE
    assert board.fw.counters().rx_ignored == 1


def test_commands_while_disarmed_do_nothing() -> None:
    board = Board()
    board.send(Command(InputMode.PWM, 0, 0.0, 5000))
    assert board.tick() is None
    assert board.fw.counters().rx_ignored == 1
    assert board.telemetry().last_cmd_seq == 0


def test_move_is_refused_while_a_fault_is_latched() -> None:
    board = Board()
    board.fw.latch(Fault.OVERTEMP)
    assert move(board).status == ErrorCode.FAULT_LATCHED
    assert not board.fw.armed


def test_only_newer_commands_apply_with_wraparound() -> None:
    board = Board()
    board.seq[HOST] = 0xFFFF_FFE0  # the host's counter is about to wrap
    move(board)
    board.send(Command(InputMode.POSITION, 100, 0.0, 0), seq=0xFFFF_FFFE)
    board.tick()
    assert board.fw.req_target == 100
    board.send(Command(InputMode.POSITION, 200, 0.0, 0), seq=0xFFFF_FFFE)  # duplicate
    board.send(Command(InputMode.POSITION, 300, 0.0, 0), seq=0xFFFF_FFF0)  # older
    board.tick()
    assert board.fw.req_target == 100
    board.send(Command(InputMode.POSITION, 400, 0.0, 0), seq=1)  # after the wrap
    board.tick()
    frame = board.telemetry()
    assert board.fw.req_target == 400
    assert frame.last_cmd_seq == 1
    assert frame.rx_stale == 2


def test_commands_sent_before_move_never_apply_after_it() -> None:
    board = Board()
    move(board)
    board.send(Command(InputMode.POSITION, 5_000, 0.0, 0))  # the one that applies
    delayed_seq = board.seq[HOST] + 1
    board.send(Request(MsgType.STOP, 10))
    board.send(Request(MsgType.CLEAR_FAULTS, 11))
    move(board)
    # A command from before the STOP turns up late (or twice): it must not resume motion.
    board.send(Command(InputMode.PWM, 0, 0.0, 9_000), seq=delayed_seq)
    board.tick()
    assert board.fw.mode != InputMode.PWM
    assert board.telemetry().rx_stale == 1


def test_late_or_repeated_heartbeats_do_not_feed_the_watchdog() -> None:
    board = Board()
    board.configure(watchdog_ms=20)
    move(board)
    old = board.seq[HOST]
    board.clock.advance(15_000_000)
    board.send(Heartbeat(hold=True), seq=old)  # a duplicate of the MOVE's number
    board.clock.advance(10_000_000)
    board.tick()
    assert board.fw.faults & Fault.WATCHDOG


# ---------------------------------------------------------------------------- watchdog
def test_watchdog_disarms_and_returning_commands_do_not_move() -> None:
    board = Board()
    board.configure(watchdog_ms=20)
    move(board)
    board.send(Command(InputMode.PWM, 0, 0.0, 3000))
    assert board.tick(41) is not None  # 20 ms of silence: still armed
    assert board.tick() is None  # 20.5 ms: tripped
    fw = board.fw
    assert fw.faults == Fault.WATCHDOG and not fw.armed and fw.holder is None
    board.send(Command(InputMode.PWM, 0, 0.0, 3000))
    assert board.tick() is None
    assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == ErrorCode.OK
    assert board.tick() is None  # cleared, but not armed until MOVE
    move(board)
    board.send(Command(InputMode.PWM, 0, 0.0, 3000))
    assert board.tick() == pytest.approx(0.3 * 25.6)


def test_heartbeats_feed_the_watchdog() -> None:
    board = Board()
    board.configure(watchdog_ms=20)
    move(board)
    for _ in range(10):
        board.tick(30)
        board.send(Heartbeat(hold=True))
    assert board.fw.armed and board.fw.faults == 0


def test_the_watchdog_judges_silence_only_up_to_the_last_read_of_the_socket() -> None:
    # A server reads the socket, then its loop is starved before the tick: the host was
    # not silent for that delay, the board did not look. The next read decides.
    board = Board()
    board.configure(watchdog_ms=20)
    move(board)
    fw = board.fw
    fed = fw.last_feed_ns
    fw.listened(fed + 15_000_000)
    board.clock.advance(60_000_000)  # the loop was starved for 45 ms after that read
    board.tick()
    assert fw.armed and fw.faults == 0
    acted = board.clock.now_ns
    fw.listened(acted)  # nothing came in: now the silence is known
    board.tick()
    assert not fw.armed and fw.faults == Fault.WATCHDOG
    assert fw.watchdog_trip_ns == acted  # stamped when it acted


def test_a_listening_heartbeat_from_the_holder_does_not_feed_the_watchdog() -> None:
    board = Board()
    board.configure(watchdog_ms=20)
    move(board)
    for _ in range(4):
        board.tick(30)
        board.send(Heartbeat(hold=False))  # released, but still listening from that address
    assert not board.fw.armed and board.fw.faults & Fault.WATCHDOG


# -------------------------------------------------------------------------------- stop
def test_stop_purges_queued_commands_and_acks_at_once() -> None:
    board = Board()
    move(board)
    for k in range(10):
        board.send(Command(InputMode.PWM, 0, 0.0, 1000 * k))
    replies = board.send(Request(MsgType.STOP, 42), OTHER)  # anyone may stop
    assert replies == [Ack(42, MsgType.STOP, ErrorCode.OK, 255)]
    assert board.tick() is None
    counters = board.fw.counters()
    assert counters.commands_purged == 10 and counters.commands_applied == 0
    assert board.fw.faults == Fault.EMERGENCY_STOP
    assert not board.fw.bridge_on
    assert move(board).status == ErrorCode.FAULT_LATCHED


# -------------------------------------------------------------------------- faults
def test_clear_keeps_overtemp_until_five_degrees_below() -> None:
    board = Board()
    board.tick(state=REST._replace(temp_c=90.0))
    assert board.fw.faults == Fault.OVERTEMP
    for temp, status in (
        (86.0, ErrorCode.FAULT_LATCHED),
        (85.0, ErrorCode.FAULT_LATCHED),
        (84.9, ErrorCode.OK),
    ):
        board.tick(state=REST._replace(temp_c=temp))
        assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == status
    assert board.fw.faults == 0


def test_overvoltage_trips_at_the_threshold_and_clears_below_it() -> None:
    board = Board()
    board.tick(state=REST._replace(v_bus_v=30.0))
    assert board.fw.faults == Fault.OVERVOLTAGE
    board.tick(state=REST._replace(v_bus_v=29.6))
    assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == ErrorCode.FAULT_LATCHED
    board.tick(state=REST._replace(v_bus_v=29.4))
    assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == ErrorCode.OK


def test_overcurrent_needs_two_milliseconds_above_the_trip() -> None:
    board = Board()
    board.configure(current_limit_ma=1000, input_mode=InputMode.PWM, pwm_offset=2000)
    move(board)
    hot = REST._replace(current_a=1.26)
    board.tick(3, state=hot)
    board.tick(state=REST._replace(current_a=1.2))  # a dip restarts the timer
    board.tick(3, state=hot)
    assert board.fw.armed
    board.tick(state=hot)
    assert board.fw.faults == Fault.OVERCURRENT and not board.fw.armed


def test_stall_trips_after_stall_ms_pushing_without_moving() -> None:
    board = Board()
    board.configure(input_mode=InputMode.POSITION, stall_ms=50, current_limit_ma=4000)
    move(board)
    board.send(Command(InputMode.POSITION, 1_000_000, 0.0, 0))
    pushing = REST._replace(current_a=3.9)
    board.tick(90, state=pushing)  # the current filter needs a few ticks to settle
    assert board.fw.armed
    board.tick(30, state=pushing)
    assert board.fw.faults == Fault.MOTOR_STALL
    assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == ErrorCode.OK


# --------------------------------------------------------------------------- control
def test_position_pid_is_p_on_counts_over_a_million() -> None:
    board = Board()
    move(board)
    board.send(Command(InputMode.POSITION, 10_000, 0.0, 0))
    voltage = board.tick()
    # 100000e-6 PWM per count * 10000 counts = 1000 PWM units = 10 % of 25.6 V.
    assert voltage == pytest.approx(2.56)
    frame = board.telemetry()
    assert (frame.pid_output, frame.pid_error, frame.pwm) == (1000, 10_000, 1000)
    assert frame.target_pos == frame.req_targ_pos == 10_000


def test_position_target_is_clamped_and_limited_current_is_flagged() -> None:
    board = Board()
    board.configure(max_position=500_000)
    move(board)
    board.send(Command(InputMode.POSITION, 10_000_000, 0.0, 0))
    voltage = board.tick()
    # Saturated PID, but the limiter allows only R * I_lim = 1.2 * 12 A at standstill.
    assert voltage == pytest.approx(1.2 * 12.0)
    frame = board.telemetry()
    assert frame.target_pos == 500_000 and frame.req_targ_pos == 10_000_000
    assert frame.motor_state & MotorState.CURRENT_LIMITED
    assert frame.pid_output == 10_000


def test_current_limit_follows_the_back_emf() -> None:
    board = Board()
    move(board)
    board.send(Command(InputMode.POSITION, 100_000_000, 0.0, 0))
    board.configure(max_position=50_000_000, current_limit_ma=2000)
    board.tick(state=REST)
    step = 20.0 * DT  # the rotor turns at 20 rad/s
    voltage = board.tick(state=REST._replace(q_r_rad=step))
    assert voltage == pytest.approx(0.3 * 20.0 + 1.2 * 2.0, rel=1e-3)


def test_integral_is_frozen_while_saturated() -> None:
    board = Board()
    board.configure(pos_i_gain=1_000_000)
    move(board)
    board.send(Command(InputMode.POSITION, 10_000_000, 0.0, 0))
    board.configure(max_position=10_000_000)
    board.tick(100)
    assert board.fw.loop._pos_integral == 0.0
    board.send(Command(InputMode.POSITION, 100, 0.0, 0))
    board.tick(2)
    assert board.fw.loop._pos_integral == pytest.approx(2 * 100 * DT)


def test_sine_bounce_target_and_its_clamp() -> None:
    board = Board()
    board.configure(
        sine_amplitude=100_000,
        sine_period_ms=100,
        max_position=60_000,
        input_mode=InputMode.SINE_BOUNCE,
    )
    move(board)
    board.tick(50)  # a quarter period: 25 ms
    frame = board.telemetry()
    assert frame.temp_targ_pos == 100_000
    assert frame.target_pos == 60_000
    board.tick(100)  # three quarters
    assert board.telemetry().temp_targ_pos == -100_000


def test_torque_mode_feeds_forward_and_limits() -> None:
    board = Board()
    move(board)
    board.send(Command(InputMode.TORQUE, 0, 5.1, 0))
    i_ref = 5.1 / (0.3 * 17)
    voltage = board.tick(state=REST._replace(current_a=i_ref))
    assert voltage == pytest.approx(1.2 * i_ref)
    board.send(Command(InputMode.TORQUE, 0, -500.0, 0))
    voltage = board.tick(state=REST._replace(current_a=-12.0))
    assert voltage == pytest.approx(-1.2 * 12.0)  # clamped to the 12 A limit
    assert board.telemetry().motor_state & MotorState.CURRENT_LIMITED


def test_pwm_mode_is_open_loop_and_idle_opens_the_bridge() -> None:
    board = Board()
    board.configure(current_limit_ma=100)
    move(board)
    board.send(Command(InputMode.PWM, 0, 0.0, -5000))
    assert board.tick() == pytest.approx(-12.8)  # no current clamp in PWM mode
    board.send(Command(InputMode.IDLE, 0, 0.0, -5000))
    assert board.tick() is None
    frame = board.telemetry()
    assert frame.pwm == 0 and not frame.motor_state & MotorState.BRIDGE_ON
    assert frame.motor_state & MotorState.ARMED


# ------------------------------------------------------------------------- telemetry
def test_telemetry_follows_the_broadcast_period_and_enable() -> None:
    board = Board()
    board.send(Heartbeat())  # subscribes
    board.tick(10)
    assert sum(isinstance(m, Telemetry) for m in board.take()) == 5  # bcast_period 2
    board.configure(bcast_period=5)
    board.tick(20)
    assert sum(isinstance(m, Telemetry) for m in board.take()) == 4
    board.configure(enable_bcast=0)
    board.tick(20)
    assert board.take() == []


def test_subscriptions_expire_and_are_capped() -> None:
    board = Board()
    hosts = [("10.0.1.1", 6000 + k) for k in range(9)]
    for host in hosts:
        board.send(Heartbeat(), host)
        board.clock.advance(1_000_000)
    assert set(board.fw.subscribers) == set(hosts[1:])  # the oldest was evicted
    board.clock.advance(2_000_000_000)
    board.tick()
    assert board.fw.subscribers == ()
    assert board.take() == []


def test_each_subscriber_sees_its_own_gapless_sequence() -> None:
    board = Board()
    board.send(Heartbeat(), HOST)
    board.send(Heartbeat(), OTHER)
    board.tick(8)
    seqs: dict[Address, list[int]] = {HOST: [], OTHER: []}
    for data, addr in board.sent:
        seqs[addr].append(decode(data, from_board=True).seq)
    for got in seqs.values():
        assert len(got) == 4
        assert got == list(range(got[0], got[0] + 4))


def test_telemetry_fields_describe_the_state() -> None:
    board = Board()
    board.configure(absolute_zero=1000)
    state = ActuatorState(1.7, 0.0, 0.09, 0.0, 0.5, 40.0, 25.0)
    board.tick(state=state)
    board.tick(state=state)
    frame = board.telemetry()
    assert frame.position == 170_000 and frame.twin_pos == 9_000
    assert frame.relative_pos == 169_000
    assert frame.deflection == 1000  # 1.7 / 17 - 0.09 = 0.01 rad
    assert frame.real_current_ma == 500
    assert frame.torque_mnm == pytest.approx(0.3 * 17 * frame.current_ma, abs=3)
    assert frame.v_supply_mv == 25_000 and frame.temp_c == 40.0
    assert frame.analog_a == round(25.0 * 4095 / 40)
    assert frame.analog_b == round(0.9 / 3.3 * 4095)
    assert frame.quick_speed == 0 and frame.mode == InputMode.IDLE


def test_out_of_range_fields_are_saturated_not_dropped() -> None:
    board = Board()
    board.configure(absolute_zero=-(2**31) + 1)
    board.send(Heartbeat())
    board.tick(2, state=REST._replace(q_r_rad=10.0))
    frames = [m for m in board.take() if isinstance(m, Telemetry)]
    assert frames and frames[-1].relative_pos == 2**31 - 1


# ------------------------------------------------------------------------------ flash
def test_save_flash_survives_a_reboot_and_load_flash_reapplies(tmp_path: Path) -> None:
    board = Board(FlashStore(tmp_path, "Test"))
    assert board.ack(Request(MsgType.LOAD_FLASH, 1)).status == ErrorCode.FLASH_EMPTY
    board.configure(pos_d_gain=4242)
    assert board.ack(Request(MsgType.SAVE_FLASH, 2)).status == ErrorCode.OK
    board.configure(pos_d_gain=1)
    assert board.ack(Request(MsgType.LOAD_FLASH, 3)).status == ErrorCode.OK
    assert board.fw.config.pos_d_gain == 4242
    rebooted = Board(FlashStore(tmp_path, "Test"))
    assert rebooted.fw.config.pos_d_gain == 4242 and rebooted.fw.faults == 0


def test_corrupt_flash_boots_defaults_with_the_fault_latched(tmp_path: Path) -> None:
    store = FlashStore(tmp_path, "Test")
    store.save(replace(BoardConfig(), pos_p_gain=7))
    data = bytearray(store.path.read_bytes())
    data[10] ^= 0xFF
    store.path.write_bytes(bytes(data))
    board = Board(FlashStore(tmp_path, "Test"))
    assert board.fw.faults == Fault.FLASH_CORRUPT
    assert board.fw.config == BoardConfig()
    assert "CRC" in board.fw.flash_error
    assert move(board).status == ErrorCode.FAULT_LATCHED
    assert board.ack(Request(MsgType.LOAD_FLASH, 1)).status == ErrorCode.FLASH_ERROR
    assert store.path.read_bytes() == bytes(data)  # kept for inspection
    assert board.ack(Request(MsgType.CLEAR_FAULTS, 1)).status == ErrorCode.OK
    assert move(board).status == ErrorCode.OK


def test_no_flash_configured_answers_flash_error() -> None:
    board = Board()
    assert board.ack(Request(MsgType.SAVE_FLASH, 1)).status == ErrorCode.FLASH_ERROR


def test_sine_phase_comes_from_ticks_and_does_not_drift() -> None:
    board = Board()
    board.configure(
        sine_amplitude=100_000,
        sine_period_ms=100,
        watchdog_ms=10_000,
        input_mode=InputMode.SINE_BOUNCE,
    )
    move(board)
    board.tick(50 * 200)  # 50 periods
    assert board.fw.armed
    assert abs(board.telemetry().temp_targ_pos) <= 1
