"""The emulator over real UDP on 127.0.0.1: raw sockets and the codec, against the running server.

Every test starts its own server on ephemeral ports, so tests never collide. Waits are
bounded by timeouts; the fixed durations are the physics the test needs to see.
"""

from __future__ import annotations

import itertools
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from backend.hyposea import HypoSeaParams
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
from sim.firmware import Firmware
from sim.params import TrueParams
from sim.server import EmulatorServer

FIELD = {lim.name: i for i, lim in enumerate(CONFIG_LIMITS)}


class RawHost:
    """A minimal synchronous host: numbered datagrams out, decoded packets in."""

    def __init__(
        self, endpoint: tuple[str, str, int], server: EmulatorServer | None = None
    ) -> None:
        name, host, port = endpoint
        self.board = (host, port)
        self.server = server
        """The server, when the test may look inside the board."""
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.seq = 0
        self.request_id = 0
        self.feeding = True
        """Send a heartbeat every 20 ms while waiting (the holder keeps the watchdog fed)."""
        self._last_beat = 0.0
        self.latest: Telemetry | None = None

    def close(self) -> None:
        self.sock.close()

    @property
    def firmware(self) -> Firmware:
        """The emulated board behind the socket (for counters the wire does not carry)."""
        assert self.server is not None
        return self.server.firmware(self.name)

    def send(self, message: Message) -> int:
        """Send one message; return its header seq."""
        self.seq += 1
        packet = Packet(0, self.seq, time.monotonic_ns() // 1000, message)
        self.sock.sendto(encode(packet), self.board)
        return self.seq

    def next_packet(self, deadline: float) -> Packet | None:
        """The next datagram from the board before ``deadline`` (monotonic s), or None."""
        while True:
            now = time.monotonic()
            if self.feeding and now - self._last_beat > 0.02:
                self._last_beat = now
                self.send(Heartbeat(hold=True))
            if now >= deadline:
                return None
            self.sock.settimeout(min(deadline - now, 0.02))
            try:
                data = self.sock.recv(2048)
            except TimeoutError:
                continue
            packet = decode(data, from_board=True)
            if isinstance(packet.message, Telemetry):
                self.latest = packet.message
            return packet

    def ask(self, make: Callable[[int], Message], timeout: float = 1.0) -> Message:
        """Send a request built from a fresh request id; return the board's answer to it."""
        self.request_id += 1
        rid = self.request_id
        self.send(make(rid))
        deadline = time.monotonic() + timeout
        while (packet := self.next_packet(deadline)) is not None:
            message = packet.message
            if not isinstance(message, Telemetry) and getattr(message, "request_id", None) == rid:
                return message
        raise AssertionError(f"no answer to {make(rid)} within {timeout} s")

    def request(self, kind: MsgType) -> Ack:
        answer = self.ask(lambda rid: Request(kind, rid))
        assert isinstance(answer, Ack)
        return answer

    def config(self) -> BoardConfig:
        report = self.ask(ConfigRequest)
        assert isinstance(report, ConfigReport)
        return report.config

    def configure(self, **fields: int) -> Ack:
        new = replace(self.config(), **fields)
        ack = self.ask(lambda rid: ConfigWrite(rid, new))
        assert isinstance(ack, Ack)
        return ack

    def wait_for(self, check: Callable[[Telemetry], bool], timeout: float) -> Telemetry:
        """The first telemetry frame that passes ``check`` within ``timeout``."""
        deadline = time.monotonic() + timeout
        while (packet := self.next_packet(deadline)) is not None:
            if isinstance(packet.message, Telemetry) and check(packet.message):
                return packet.message
        raise AssertionError(f"telemetry never passed the check in {timeout} s; last {self.latest}")

    def frames(self, seconds: float) -> list[tuple[int, Telemetry]]:
        """(board timestamp us, frame) of every telemetry frame for ``seconds``."""
        deadline = time.monotonic() + seconds
        out = []
        while (packet := self.next_packet(deadline)) is not None:
            if isinstance(packet.message, Telemetry):
                out.append((packet.timestamp_us, packet.message))
        return out


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Callable[..., RawHost]]:
    """Start a server (kwargs as EmulatorServer's) and return a host talking to its board."""
    servers: list[EmulatorServer] = []
    hosts: list[RawHost] = []

    def start(**kwargs: object) -> RawHost:
        kwargs.setdefault("flash_dir", tmp_path / "flash")
        server = EmulatorServer(port=0, **kwargs)  # type: ignore[arg-type]
        servers.append(server)
        server.start()
        host = RawHost(server.endpoints[0], server)
        hosts.append(host)
        return host

    yield start
    for host in hosts:
        host.close()
    for server in servers:
        server.stop()
        assert server.stats().loop_errors == 0, server.stats().last_loop_error


def arm(host: RawHost, **fields: int) -> None:
    if fields:
        assert host.configure(**fields).status == ErrorCode.OK
    assert host.request(MsgType.MOVE).status == ErrorCode.OK


def command(
    host: RawHost, mode: InputMode, position: int = 0, torque: float = 0.0, pwm: int = 0
) -> None:
    host.send(Command(mode, position, torque, pwm))


def has(fault: Fault) -> Callable[[Telemetry], bool]:
    return lambda frame: bool(frame.faults & fault)


# ---------------------------------------------------------------------------- config
def test_config_round_trip(serve: Callable[..., RawHost]) -> None:
    host = serve()
    info = host.ask(lambda rid: Request(MsgType.INFO_REQUEST, rid))
    assert info == BoardInfo(host.request_id, "Bench", 1, COUNTS_PER_RAD)
    assert host.configure(pos_p_gain=123_456, pos_d_gain=789).status == ErrorCode.OK
    config = host.config()
    assert (config.pos_p_gain, config.pos_d_gain) == (123_456, 789)


def test_refused_write_names_the_field_and_keeps_the_config(serve: Callable[..., RawHost]) -> None:
    host = serve()
    before = host.config()
    ack = host.configure(current_limit_ma=50_000)
    assert ack.status == ErrorCode.OUT_OF_RANGE
    assert ack.field_index == FIELD["current_limit_ma"]
    assert host.config() == before


def test_malformed_datagrams_are_counted_and_the_board_answers_on(
    serve: Callable[..., RawHost],
) -> None:
    host = serve()
    for junk in (b"", b"hello", encode(Packet(0, 1, 0, Heartbeat()))[:-1] + b"!"):
        host.sock.sendto(junk, host.board)
    frame = host.wait_for(lambda f: f.rx_malformed == 3, timeout=1.0)
    assert frame.faults == 0
    assert host.config() == BoardConfig()


# ------------------------------------------------------------------------- input modes
def test_position_mode_reaches_the_target(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host, input_mode=InputMode.POSITION)
    command(host, InputMode.POSITION, position=500_000)
    frame = host.wait_for(lambda f: abs(f.position - 500_000) < 10_000, timeout=1.0)
    assert frame.target_pos == 500_000 and frame.mode == InputMode.POSITION
    # The pendulum follows the rotor through the spring: 5 rad / 17 = 0.29 rad.
    swing = [f.twin_pos for _, f in host.frames(0.5)]
    assert all(abs(f.position - 500_000) < 20_000 for _, f in host.frames(0.05))
    assert 0.1 * COUNTS_PER_RAD < max(swing) < 0.6 * COUNTS_PER_RAD


def test_sine_bounce_oscillates_at_the_configured_period(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host, input_mode=InputMode.SINE_BOUNCE, sine_period_ms=200, sine_amplitude=100_000)
    frames = host.frames(0.65)
    # Time by frame count: a frame every 2 control ticks (1 ms of the board's own time), which
    # a loaded machine cannot stretch the way it stretches wall-clock timestamps.
    rising = [
        k
        for k, ((_, a), (_, b)) in enumerate(itertools.pairwise(frames))
        if a.position < 0 <= b.position
    ]
    assert len(rising) >= 2
    periods_ms = [float(b - a) for a, b in itertools.pairwise(rising)]
    assert all(abs(p - 200) < 10 for p in periods_ms), periods_ms
    assert max(f.position for _, f in frames) > 80_000
    assert max(abs(f.temp_targ_pos) for _, f in frames) <= 100_000


@pytest.mark.parametrize("torque_nm", [5.0, -5.0])
def test_torque_mode_drives_the_expected_current(
    serve: Callable[..., RawHost], torque_nm: float
) -> None:
    host = serve()
    arm(host)
    command(host, InputMode.TORQUE, torque=torque_nm)
    expected_ma = torque_nm / (0.3 * 17) * 1000  # ~980 mA
    # The soft spring lets the rotor race ahead at first (back-EMF caps the current); once
    # the spring is wound the current loop holds the current.
    frames = [f for _, f in host.frames(0.35)][100:]
    assert all(f.mode == InputMode.TORQUE and f.armed for f in frames)
    currents = sorted(f.current_ma for f in frames)
    assert currents[len(currents) // 2] == pytest.approx(expected_ma, rel=0.05)
    torques = sorted(f.torque_mnm for f in frames)
    assert torques[len(torques) // 2] == pytest.approx(torque_nm * 1000, rel=0.05)


def test_pwm_mode_spins_the_rotor(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host)
    command(host, InputMode.PWM, pwm=2000)
    # 20 % of 25.6 V over K_T 0.3: about 17 rad/s without load.
    frame = host.wait_for(lambda f: f.velocity > 12 * COUNTS_PER_RAD, timeout=1.0)
    assert frame.pwm == 2000 and frame.motor_state & MotorState.BRIDGE_ON


def test_idle_leaves_the_current_at_zero(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host)  # the default input mode is IDLE
    frames = [f for _, f in host.frames(0.2)]
    assert frames and all(f.armed and not f.motor_state & MotorState.BRIDGE_ON for f in frames)
    assert all(abs(f.real_current_ma) < 60 and f.pwm == 0 for f in frames)


# ------------------------------------------------------------------------------ faults
def clear(host: RawHost) -> ErrorCode:
    return ErrorCode(host.request(MsgType.CLEAR_FAULTS).status)


def test_overcurrent_in_pwm_mode_with_a_low_limit(serve: Callable[..., RawHost]) -> None:
    host = serve()
    # 30 % duty spins the rotor against friction and the spring with about 0.8 A: more
    # than 1.25 x 0.5 A for longer than 2 ms.
    arm(host, current_limit_ma=500)
    command(host, InputMode.PWM, pwm=3000)
    frame = host.wait_for(has(Fault.OVERCURRENT), timeout=1.0)
    assert not frame.armed and not frame.motor_state & MotorState.BRIDGE_ON
    assert clear(host) == ErrorCode.OK
    assert host.request(MsgType.MOVE).status == ErrorCode.OK


def test_overtemp_while_driving_current(serve: Callable[..., RawHost]) -> None:
    # A winding with little heat capacity, so that a few watts heat it within a second.
    host = serve(params=TrueParams(hyposea=HypoSeaParams(thermal_c_j_per_k=0.2)))
    arm(host, overtemp_c=30, stall_ms=10_000)
    command(host, InputMode.TORQUE, torque=20.0)
    frame = host.wait_for(has(Fault.OVERTEMP), timeout=3.0)
    assert frame.temp_c >= 29.9 and not frame.armed
    assert clear(host) == ErrorCode.FAULT_LATCHED  # still hotter than 30 - 5 C
    assert host.configure(overtemp_c=90).status == ErrorCode.OK
    assert clear(host) == ErrorCode.OK


def test_overvoltage_from_a_low_threshold(serve: Callable[..., RawHost]) -> None:
    host = serve()
    assert host.configure(overvoltage_mv=25_000).status == ErrorCode.OK  # below the 25.6 V bus
    host.wait_for(has(Fault.OVERVOLTAGE), timeout=1.0)
    assert host.request(MsgType.MOVE).status == ErrorCode.FAULT_LATCHED
    assert clear(host) == ErrorCode.FAULT_LATCHED
    assert host.configure(overvoltage_mv=30_000).status == ErrorCode.OK
    assert clear(host) == ErrorCode.OK


def test_overvoltage_from_regeneration(serve: Callable[..., RawHost]) -> None:
    # A supply with 0.2 ohm inside: braking the spinning rotor at half duty pushes current
    # back into it and lifts the bus above 25.8 V.
    host = serve(params=TrueParams(hyposea=HypoSeaParams(supply_r_ohm=0.2)))
    arm(host, overvoltage_mv=25_800)
    command(host, InputMode.PWM, pwm=10_000)
    host.wait_for(lambda f: f.velocity > 75 * COUNTS_PER_RAD, timeout=1.0)
    command(host, InputMode.PWM, pwm=5000)
    frame = host.wait_for(has(Fault.OVERVOLTAGE), timeout=1.0)
    assert frame.faults == Fault.OVERVOLTAGE


def test_stall_against_the_hard_stop(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(
        host,
        input_mode=InputMode.POSITION,
        max_position=50_000_000,
        current_limit_ma=4000,
        stall_ms=100,
    )
    command(host, InputMode.POSITION, position=8_000_000)  # 80 rad / 17 = 4.7 rad: far past
    frame = host.wait_for(has(Fault.MOTOR_STALL), timeout=3.0)
    assert frame.twin_pos > 2.5 * COUNTS_PER_RAD  # resting on the 2.6 rad stop
    assert clear(host) == ErrorCode.OK


def test_emergency_stop(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host)
    command(host, InputMode.PWM, pwm=1500)
    host.wait_for(lambda f: f.velocity > 5 * COUNTS_PER_RAD, timeout=1.0)
    assert host.request(MsgType.STOP).status == ErrorCode.OK
    frame = host.wait_for(has(Fault.EMERGENCY_STOP), timeout=0.5)
    assert not frame.armed and frame.pwm == 0
    assert host.request(MsgType.MOVE).status == ErrorCode.FAULT_LATCHED
    assert clear(host) == ErrorCode.OK
    assert host.request(MsgType.MOVE).status == ErrorCode.OK


def test_stop_wins_over_a_flood_of_commands(serve: Callable[..., RawHost]) -> None:
    host = serve()
    arm(host)
    fw = host.firmware
    for k in range(300):
        command(host, InputMode.PWM, pwm=1000 + k)
    host.request_id += 1
    stop_id = host.request_id
    sent = time.monotonic()
    for _ in range(5):  # UDP may drop a datagram on a full buffer: retry, as a host would
        host.send(Request(MsgType.STOP, stop_id))
        deadline = time.monotonic() + 0.2
        while (packet := host.next_packet(deadline)) is not None:
            if isinstance(packet.message, Ack) and packet.message.request_id == stop_id:
                break
        else:
            continue
        break
    else:
        raise AssertionError("STOP was never acknowledged")
    assert time.monotonic() - sent < 0.5
    applied = fw.counters().commands_applied
    frame = host.wait_for(has(Fault.EMERGENCY_STOP), timeout=0.5)
    assert not frame.motor_state & MotorState.BRIDGE_ON
    for _ in range(20):
        command(host, InputMode.PWM, pwm=5000)
    host.frames(0.05)
    assert fw.counters().commands_applied == applied  # nothing applies after the STOP
    assert not fw.bridge_on


def test_watchdog_disables_within_two_timeouts_and_needs_clear_and_move(
    serve: Callable[..., RawHost],
) -> None:
    host = serve()
    arm(host, watchdog_ms=50)
    command(host, InputMode.PWM, pwm=1500)
    host.wait_for(lambda f: f.velocity > 5 * COUNTS_PER_RAD, timeout=1.0)
    host.feeding = False
    quiet_since_us = time.monotonic_ns() // 1000  # the board's clock is this clock
    deadline = time.monotonic() + 1.0
    while (packet := host.next_packet(deadline)) is not None:
        frame = packet.message
        if isinstance(frame, Telemetry) and not frame.motor_state & MotorState.BRIDGE_ON:
            break
    else:
        raise AssertionError("the watchdog never opened the bridge")
    assert packet.timestamp_us - quiet_since_us < 2 * 50_000
    assert frame.faults == Fault.WATCHDOG and not frame.armed
    # The host comes back: its commands do not move the motor.
    host.feeding = True
    for _ in range(5):
        command(host, InputMode.PWM, pwm=1500)
        host.frames(0.02)
    frames = [f for _, f in host.frames(0.05)]
    assert all(f.pwm == 0 and not f.armed for f in frames)
    assert clear(host) == ErrorCode.OK
    assert host.request(MsgType.MOVE).status == ErrorCode.OK
    command(host, InputMode.PWM, pwm=1500)
    host.wait_for(lambda f: f.pwm == 1500 and f.armed, timeout=0.5)


# ------------------------------------------------------------------------------- flash
def test_flash_survives_an_emulator_restart(serve: Callable[..., RawHost], tmp_path: Path) -> None:
    flash_dir = tmp_path / "boards"
    first = serve(flash_dir=flash_dir)
    assert first.configure(pos_i_gain=4321, watchdog_ms=250).status == ErrorCode.OK
    assert first.request(MsgType.SAVE_FLASH).status == ErrorCode.OK
    assert first.server is not None
    first.server.stop()
    assert (flash_dir / "Bench.flash").exists()
    second = serve(flash_dir=flash_dir)
    config = second.config()
    assert (config.pos_i_gain, config.watchdog_ms) == (4321, 250)
    assert second.wait_for(lambda f: True, timeout=1.0).faults == 0


def test_corrupt_flash_latches_flash_corrupt(serve: Callable[..., RawHost], tmp_path: Path) -> None:
    flash_dir = tmp_path / "boards"
    flash_dir.mkdir()
    junk = b"JMFL" + b"\x01\x00" + b"garbage" * 8
    (flash_dir / "Bench.flash").write_bytes(junk)
    host = serve(flash_dir=flash_dir)
    frame = host.wait_for(lambda f: True, timeout=1.0)
    assert frame.faults == Fault.FLASH_CORRUPT
    assert host.config() == BoardConfig()
    assert host.request(MsgType.MOVE).status == ErrorCode.FAULT_LATCHED
    assert host.request(MsgType.LOAD_FLASH).status == ErrorCode.FLASH_ERROR
    assert (flash_dir / "Bench.flash").read_bytes() == junk
    assert clear(host) == ErrorCode.OK
    assert host.request(MsgType.MOVE).status == ErrorCode.OK


# ----------------------------------------------------------------------- several boards
def test_each_board_has_its_own_port_and_name(tmp_path: Path) -> None:
    with EmulatorServer(port=0, count=3, flash_dir=tmp_path) as server:
        endpoints = server.endpoints
        assert [name for name, _, _ in endpoints] == ["Bench1", "Bench2", "Bench3"]
        assert len({port for _, _, port in endpoints}) == 3
        for endpoint in endpoints:
            host = RawHost(endpoint)
            try:
                info = host.ask(lambda rid: Request(MsgType.INFO_REQUEST, rid))
                assert isinstance(info, BoardInfo) and info.name == endpoint[0]
            finally:
                host.close()
