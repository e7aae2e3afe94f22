"""The emulated HypoSEA board firmware: datagrams in, replies and telemetry out, volts to the motor.

Pure board logic: no sockets, no MuJoCo. ``receive`` handles one datagram as the board's
receive interrupt would (STOP acts right there); ``tick`` runs one control period on the
plant's measured state and returns the motor voltage. Replies leave through the ``send``
callable, and time comes from an injected clock, so tests drive it deterministically.
Semantics are written down in docs/emulator.md.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Final

from drivers.errors import ProtocolError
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
from drivers.protocol import U32, decode, encode, seq_newer
from sim.actuator import ActuatorState
from sim.clock import Clock
from sim.control import ControlLoop, FirmwareConstants
from sim.errors import FlashError
from sim.flash import FlashStore
from sim.frames import adc_bus, adc_winding, saturated
from sim.telemetry_packer import pack_telemetry

Address = tuple[str, int]
#: Where the board's datagrams go: ``send(data, address)``.
Send = Callable[[bytes, Address], None]

_NO_FIELD: Final = 255
_FIELD_INDEX: Final = {limit.name: i for i, limit in enumerate(CONFIG_LIMITS)}
_CURRENT_LIMIT_FIELD: Final = _FIELD_INDEX["current_limit_ma"]
_IDLE: Final = int(InputMode.IDLE)
_ARMED: Final = int(MotorState.ARMED)
_BRIDGE_ON: Final = int(MotorState.BRIDGE_ON)
_LIMITED: Final = int(MotorState.CURRENT_LIMITED)
_HELD: Final = int(MotorState.HELD)
_HALF_MS_NS: Final = 500_000


@dataclass(frozen=True, slots=True)
class FirmwareCounters:
    """A snapshot of a board's receive and transmit counters since boot."""

    rx_valid: int
    """Datagrams that decoded and were addressed to this board."""
    rx_malformed: int
    """Datagrams rejected by the codec or addressed to another board id."""
    malformed_by_reason: tuple[tuple[str, int], ...]
    """rx_malformed split by ``ProtocolReason`` value (and "wrong_board")."""
    rx_stale: int
    """Commands dropped because their seq was not newer than the last applied one."""
    rx_ignored: int
    """Commands from a non-holder or while disarmed: no effect."""
    commands_applied: int
    commands_purged: int
    """Queued commands dropped unapplied by STOP or another disarm."""
    queue_overflow: int
    """Commands dropped because the queue was full."""
    handler_errors: int
    """Unexpected exceptions while handling a datagram (caught; the board kept running)."""
    last_handler_error: str
    tx_datagrams: int
    telemetry_sent: int


class _Peer:
    """A telemetry subscriber: when it expires and its own sequence counter."""

    __slots__ = ("expires_ns", "seq")

    def __init__(self, expires_ns: int, seq: int) -> None:
        self.expires_ns = expires_ns
        self.seq = seq


class Firmware:
    """One emulated HypoSEA board (see the module docstring)."""

    def __init__(
        self,
        name: str,
        board_id: int,
        *,
        dt_s: float,
        clock: Clock,
        send: Send,
        sample_clock: Clock | None = None,
        flash: FlashStore | None = None,
        constants: FirmwareConstants | None = None,
        seed: int = 0,
    ) -> None:
        self.name = name
        self.board_id = board_id
        self.constants = constants or FirmwareConstants()
        self._clock = clock
        # Two clocks: datagrams are handled, the watchdog checked and replies stamped on the
        # receive clock (when it happens); telemetry is stamped on the sample clock (when
        # the sampled step was due), so that a loop running behind neither shifts STOP and
        # watchdog timing nor bunches telemetry stamps together.
        self._sample_clock = sample_clock or clock
        self._send = send
        self._flash = flash
        self._dt_ns = round(dt_s * 1e9)
        self.loop = ControlLoop(self.constants, dt_s, seed)
        self._k_t_n = self.constants.k_t_nm_per_a * self.constants.gear_ratio
        """K_T N: the joint torque per amp that telemetry reports."""
        """Sensors and controllers (read for inspection)."""
        self._sub_ns = round(self.constants.subscription_s * 1e9)
        self._peers: dict[Address, _Peer] = {}
        self._expiry_bound_ns = 0
        """No subscriber expires before this: broadcasts skip the expiry scan until then."""
        self._queue: deque[tuple[Command, int]] = deque()
        self._ticks = 0
        self._next_bcast_ns = self._dt_ns  # the broadcast grid starts at the first tick
        self._limited_since_bcast = False
        # Host-facing state.
        self.config = BoardConfig()
        self.faults = 0
        """Latched ``Fault`` bits."""
        self.armed = False
        self.holder: Address | None = None
        self.mode = _IDLE
        self.req_target = 0
        self.torque_nm = 0.0
        self.pwm_offset = 0
        self.last_cmd_seq = 0
        self._cmd_floor = 0
        """Commands must be newer than this: the last applied one, or the arming MOVE."""
        self._feed_seq = 0
        """Newest datagram seq from the holder that fed the watchdog."""
        self._armed_by = 0
        self._last_feed_ns = 0
        self._heard_ns = 0
        """Receive-clock time up to which the board's socket was read (0: not tracked)."""
        self.watchdog_trip_ns = 0
        """The board clock's time of the last watchdog trip (0: never)."""
        self._mode_start_ns = 0
        # Counters.
        self._rx_valid = 0
        self._rx_malformed = 0
        self._malformed: dict[str, int] = {}
        self._rx_stale = 0
        self._rx_ignored = 0
        self._applied = 0
        self._purged = 0
        self._overflow = 0
        self._errors = 0
        self._last_error = ""
        self._tx = 0
        self._telemetry = 0
        self.flash_error = ""
        """What was wrong with the flash at its last failed read or write."""
        self._boot_flash()

    # ----------------------------------------------------------------- state for callers
    @property
    def bridge_on(self) -> bool:
        """True while the power stage drives the motor."""
        return self.armed and self.loop.bridge_on

    @property
    def last_feed_ns(self) -> int:
        """The board clock's time of the last datagram that fed the watchdog (or armed it)."""
        return self._last_feed_ns

    @property
    def subscribers(self) -> tuple[Address, ...]:
        """Addresses that receive telemetry."""
        return tuple(self._peers)

    def counters(self) -> FirmwareCounters:
        """The receive and transmit counters now."""
        return FirmwareCounters(
            rx_valid=self._rx_valid,
            rx_malformed=self._rx_malformed,
            malformed_by_reason=tuple(sorted(self._malformed.items())),
            rx_stale=self._rx_stale,
            rx_ignored=self._rx_ignored,
            commands_applied=self._applied,
            commands_purged=self._purged,
            queue_overflow=self._overflow,
            handler_errors=self._errors,
            last_handler_error=self._last_error,
            tx_datagrams=self._tx,
            telemetry_sent=self._telemetry,
        )

    # ------------------------------------------------------------------------- receive
    def receive(self, data: bytes, addr: Address) -> None:
        """Handle one datagram from ``addr`` now; never raises."""
        try:
            try:
                packet = decode(data, from_board=False)
            except ProtocolError as err:
                self._count_malformed(err.reason.value)
                return
            if packet.board_id not in (0, self.board_id):
                self._count_malformed("wrong_board")
                return
            self._rx_valid += 1
            now = self._clock.monotonic_ns()
            self._subscribe(addr, now)
            self._handle(packet, addr, now)
        except Exception as err:  # the board must survive any datagram
            self._errors += 1
            self._last_error = f"{type(err).__name__}: {err}"

    def _count_malformed(self, reason: str) -> None:
        self._rx_malformed += 1
        self._malformed[reason] = self._malformed.get(reason, 0) + 1

    def _handle(self, packet: Packet, addr: Address, now: int) -> None:
        message = packet.message
        if isinstance(message, Command):
            if self.armed and addr == self.holder:
                self._feed(packet.seq, now)
                if not seq_newer(packet.seq, self._cmd_floor):
                    # Older than the last applied command or than the MOVE that armed us.
                    self._rx_stale += 1
                    return
                if len(self._queue) >= self.constants.command_queue:
                    self._queue.popleft()
                    self._overflow += 1
                self._queue.append((message, packet.seq))
            else:
                self._rx_ignored += 1
        elif isinstance(message, Heartbeat):
            # A listening heartbeat from the holder's address (it released the board) must
            # not keep the motor armed: only a holding one feeds the watchdog.
            if message.hold and self.armed and addr == self.holder:
                self._feed(packet.seq, now)
        elif isinstance(message, Request):
            self._request(message, addr, now, packet.seq)
        elif isinstance(message, ConfigRequest):
            self._reply(addr, ConfigReport(message.request_id, self.config), now)
        elif isinstance(message, ConfigWrite):
            self._config_write(message, addr, now)

    def _feed(self, seq: int, now: int) -> None:
        # Only a datagram newer than any before feeds the watchdog: a duplicate or a late
        # one proves the host was alive once, not that it is now.
        if seq_newer(seq, self._feed_seq):
            self._feed_seq = seq
            self._last_feed_ns = now

    def _request(self, req: Request, addr: Address, now: int, seq: int) -> None:
        kind = req.kind
        if kind == MsgType.STOP:
            # Safety first, from anyone: drop what is queued and open the bridge now.
            self.latch(Fault.EMERGENCY_STOP)
            self._ack(addr, req, ErrorCode.OK, now)
        elif kind == MsgType.MOVE:
            self._ack(addr, req, self._move(addr, req.request_id, now, seq), now)
        elif kind == MsgType.CLEAR_FAULTS:
            self.faults &= self.loop.persisting_faults(self.config)
            self._ack(addr, req, ErrorCode.FAULT_LATCHED if self.faults else ErrorCode.OK, now)
        elif kind == MsgType.SAVE_FLASH:
            self._ack(addr, req, self._save_flash(), now)
        elif kind == MsgType.LOAD_FLASH:
            code = self._load_flash(addr)
            # The only field LOAD_FLASH refuses is a Current Limit above this motor's rating.
            field = _CURRENT_LIMIT_FIELD if code == ErrorCode.OUT_OF_RANGE else _NO_FIELD
            self._reply(addr, Ack(req.request_id, req.kind, code, field), now)
        elif kind == MsgType.INFO_REQUEST:
            info = BoardInfo(
                req.request_id, self.name, self.constants.firmware_version, COUNTS_PER_RAD
            )
            self._reply(addr, info, now)

    def _move(self, addr: Address, request_id: int, now: int, seq: int) -> ErrorCode:
        if self.faults:
            return ErrorCode.FAULT_LATCHED
        if self.armed and addr != self.holder:
            return ErrorCode.NOT_HOLDER
        if self.armed and request_id == self._armed_by:
            # A re-sent MOVE (its ACK was lost): idempotent, keep what commands did since.
            self._feed(seq, now)
            return ErrorCode.OK
        self._armed_by = request_id
        self._purge()
        self.armed = True
        self.holder = addr
        self.mode = self.config.input_mode
        # Start from where the rotor is: MOVE never makes the motor jump.
        self.req_target = self.loop.position
        self.torque_nm = 0.0
        self.pwm_offset = self.config.pwm_offset
        self.last_cmd_seq = 0
        # Commands sent before this MOVE (delayed or duplicated on the way) never apply:
        # re-arming must not resume stale motion.
        self._cmd_floor = seq
        self._feed_seq = seq
        self._last_feed_ns = now
        self._mode_start_ns = self._ticks * self._dt_ns
        self.loop.reset()
        return ErrorCode.OK

    def _config_write(self, message: ConfigWrite, addr: Address, now: int) -> None:
        if self.armed and addr != self.holder:
            self._reply(
                addr,
                Ack(message.request_id, MsgType.CONFIG_WRITE, ErrorCode.NOT_HOLDER, _NO_FIELD),
                now,
            )
            return
        code, field, _detail = message.config.validate()
        if code == ErrorCode.OK and self._over_rating(message.config):
            code, field = ErrorCode.OUT_OF_RANGE, "current_limit_ma"
        if code == ErrorCode.OK:
            self._apply_config(message.config)
        index = _FIELD_INDEX.get(field, _NO_FIELD) if field else _NO_FIELD
        self._reply(addr, Ack(message.request_id, MsgType.CONFIG_WRITE, code, index), now)

    def _over_rating(self, config: BoardConfig) -> str:
        """Why ``config`` asks more current than this build's motor is rated for ("" if not).

        The wire's range spans every motor build (``sim.motors``); a build refuses a limit
        above its own motor's, as it refuses any value out of range."""
        top = self.constants.current_limit_max_ma
        if config.current_limit_ma <= top:
            return ""
        return (
            f"current_limit_ma={config.current_limit_ma} is above this build's motor rating "
            f"of {top} mA"
        )

    def _apply_config(self, new: BoardConfig) -> None:
        old = self.config
        self.config = new
        if (new.bcast_period, new.enable_bcast) != (old.bcast_period, old.enable_bcast):
            # The new period starts at once: a frame at the next tick, then every period.
            self._next_bcast_ns = (self._ticks + 1) * self._dt_ns
        # The panel's "Desired Pos." and "PWM Offset" act when written.
        if new.desired_position != old.desired_position:
            self.req_target = new.desired_position
        if new.pwm_offset != old.pwm_offset:
            self.pwm_offset = new.pwm_offset

    # --------------------------------------------------------------------------- flash
    def _boot_flash(self) -> None:
        if self._flash is None:
            return
        try:
            saved = self._flash.load()
        except FlashError as err:
            # Defaults, and refuse to arm until an operator has seen it.
            self.faults |= int(Fault.FLASH_CORRUPT)
            self.flash_error = str(err)
            return
        over = self._over_rating(saved) if saved is not None else ""
        if over:
            self.faults |= int(Fault.FLASH_CORRUPT)
            self.flash_error = over
        elif saved is not None:
            self.config = saved

    def _save_flash(self) -> ErrorCode:
        if self._flash is None:
            return ErrorCode.FLASH_ERROR
        try:
            self._flash.save(self.config)
        except FlashError as err:
            self.flash_error = str(err)
            return ErrorCode.FLASH_ERROR
        return ErrorCode.OK

    def _load_flash(self, addr: Address) -> ErrorCode:
        if self.armed and addr != self.holder:
            return ErrorCode.NOT_HOLDER
        if self._flash is None:
            return ErrorCode.FLASH_ERROR
        try:
            saved = self._flash.load()
        except FlashError as err:
            self.flash_error = str(err)
            return ErrorCode.FLASH_ERROR
        if saved is None:
            return ErrorCode.FLASH_EMPTY
        over = self._over_rating(saved)
        if over:
            self.flash_error = over
            return ErrorCode.OUT_OF_RANGE
        self._apply_config(saved)
        return ErrorCode.OK

    # ----------------------------------------------------------------------- arming
    def latch(self, fault: Fault | int) -> None:
        """Latch fault bits: disarm, open the bridge, release the holder."""
        self.faults |= int(fault)
        self.disarm()

    def listened(self, now_ns: int) -> None:
        """The board's datagrams were read up to ``now_ns`` (receive clock); called by a
        server after each look at its sockets, so that the watchdog never counts a loop's
        own delay between reading and ticking as the host's silence."""
        self._heard_ns = now_ns

    def disarm(self) -> None:
        """Open the bridge and forget the holder and whatever commands are queued."""
        self._purge()
        self.armed = False
        self.holder = None
        self.mode = _IDLE
        self.loop.off()

    def _purge(self) -> None:
        self._purged += len(self._queue)
        self._queue.clear()

    # -------------------------------------------------------------------------- tick
    def measure(self, state: ActuatorState) -> None:
        """Sample the sensors without running control (at boot, before the first tick)."""
        self.loop.measure(state)

    def tick(self, state: ActuatorState) -> float | None:
        """One control period on the measured state: the motor voltage, or None (bridge off)."""
        # Runs every physics step on every board: plain attribute reads, few calls.
        self._ticks = ticks = self._ticks + 1
        t_ns = ticks * self._dt_ns
        loop = self.loop
        loop.measure(state)
        queue = self._queue
        while queue:
            self._apply_command(*queue.popleft(), t_ns)
        found = loop.detect_faults(self.config)
        if found:
            self.latch(found)
        if self.armed:
            config = self.config
            now = self._clock.monotonic_ns()
            # Silence is known only up to the last read of the socket: a datagram that came
            # in since waits for the next read, as one in a real board's receive interrupt
            # would not. The trip itself is stamped with the time it acts.
            heard = self._heard_ns or now
            if heard - self._last_feed_ns > config.watchdog_ms * 1_000_000:
                self.watchdog_trip_ns = now
                self.latch(Fault.WATCHDOG)
        if self.armed:
            voltage = loop.run(
                self.mode,
                self.config,
                self.req_target,
                self.torque_nm,
                self.pwm_offset,
                (t_ns - self._mode_start_ns) * 1e-9,
            )
        else:
            loop.off()
            voltage = None
        if loop.limited:
            self._limited_since_bcast = True
        if t_ns >= self._next_bcast_ns:
            period_ns = self.config.bcast_period * _HALF_MS_NS
            self._next_bcast_ns += period_ns
            if self._next_bcast_ns <= t_ns:  # fell behind (or just started): resync
                self._next_bcast_ns = t_ns + period_ns
            self._broadcast()
        return voltage

    def _apply_command(self, cmd: Command, seq: int, t_ns: int) -> None:
        if not seq_newer(seq, self._cmd_floor):  # reordered within the queue
            self._rx_stale += 1
            return
        self._cmd_floor = seq
        self.last_cmd_seq = seq
        if cmd.mode != self.mode:
            self.loop.reset()
            self._mode_start_ns = t_ns
        self.mode = cmd.mode
        self.req_target = cmd.position
        self.torque_nm = cmd.torque_nm
        self.pwm_offset = cmd.pwm_offset
        self._applied += 1

    # --------------------------------------------------------------------- telemetry
    def telemetry(self) -> Telemetry:
        """The telemetry frame of the board's state now."""
        return Telemetry(*self._telemetry_values())

    def _telemetry_values(self) -> tuple[int | float, ...]:
        """The ``Telemetry`` fields now, in field order (what a broadcast packs)."""
        loop = self.loop
        state = self.mode
        if self.armed:
            state |= _ARMED
        if self.bridge_on:
            state |= _BRIDGE_ON
        if self._limited_since_bcast or loop.limited:
            state |= _LIMITED
        if self.holder is not None:
            state |= _HELD
        current = loop.current_a
        v_bus = loop.v_bus_v
        position = loop.position
        return (
            position,
            round(loop.velocity),
            round(self._k_t_n * current * 1000.0),  # torque_mnm
            loop.pid_output,
            loop.pid_error,
            round(current * 1000.0),  # current_ma
            loop.temp_c,
            round(v_bus * 1000.0),  # v_supply_mv
            self.faults,
            adc_bus(v_bus),  # analog_a
            adc_winding(loop.temp_c),  # analog_b
            loop.deflection_counts(),
            round(loop.quick_speed),
            state,  # motor_state
            round(loop.current_raw_a * 1000.0),  # real_current_ma
            position - self.config.absolute_zero,  # relative_pos
            loop.target_pos,
            loop.temp_targ_pos,
            self.req_target,
            loop.twin_pos,
            loop.pwm,
            self.last_cmd_seq,
            self._rx_malformed & U32,
            self._rx_stale & U32,
        )

    def _broadcast(self) -> None:
        now = self._clock.monotonic_ns()
        peers = self._peers
        if now > self._expiry_bound_ns:
            for addr in [a for a, p in peers.items() if p.expires_ns < now]:
                del peers[addr]
            self._expiry_bound_ns = min((p.expires_ns for p in peers.values()), default=now)
        if not peers or not self.config.enable_bcast:
            return
        values = self._telemetry_values()
        self._limited_since_bcast = False
        board_id = self.board_id
        stamp_us = self._sample_clock.monotonic_ns() // 1000
        for addr, peer in peers.items():
            # What ``_reply`` does for any message, on the packed fast path (same bytes).
            peer.seq = seq = (peer.seq + 1) & U32
            data = pack_telemetry(board_id, seq, stamp_us, values)
            if data is None:
                # A field left its wire range (an int32 position after minutes of spinning,
                # a huge absolute_zero): saturate the ints rather than go silent.
                frame = saturated(Telemetry(*values))
                data = encode(Packet(board_id, seq, stamp_us, frame))
            self._tx += 1
            self._send(data, addr)
            self._telemetry += 1

    def _subscribe(self, addr: Address, now: int) -> None:
        peer = self._peers.get(addr)
        if peer is not None:
            # Only ever later: the expiry bound stays a lower bound of every expiry.
            peer.expires_ns = now + self._sub_ns
            return
        if len(self._peers) >= self.constants.max_subscribers:
            oldest = min(self._peers, key=lambda a: self._peers[a].expires_ns)
            del self._peers[oldest]
        # A new peer's sequence starts at the board's datagram count, so a host that was
        # evicted and comes back still sees its sequence move forward.
        self._peers[addr] = _Peer(now + self._sub_ns, self._tx & U32)
        self._expiry_bound_ns = min(self._expiry_bound_ns, now + self._sub_ns)

    def _ack(self, addr: Address, req: Request, status: ErrorCode, now: int) -> None:
        self._reply(addr, Ack(req.request_id, req.kind, status, _NO_FIELD), now)

    def _reply(self, addr: Address, message: Message, now: int) -> None:
        peer = self._peers.get(addr)
        if peer is None:  # replies go to subscribers only; _subscribe ran first
            return
        peer.seq = (peer.seq + 1) & U32
        packet = Packet(self.board_id, peer.seq, now // 1000, message)
        try:
            data = encode(packet)
        except ProtocolError:
            if not isinstance(message, Telemetry):
                raise
            # A field left its wire range (an int32 position after minutes of spinning, a
            # huge absolute_zero): saturate the ints rather than go silent.
            data = encode(replace(packet, message=saturated(message)))
        self._tx += 1
        self._send(data, addr)
