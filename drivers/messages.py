"""Protocol values: one frozen dataclass per message of docs/protocol.md.

These are the values that flow from the wire into the rest of the console. They hold wire
units (counts, mA, mV) so that a frame re-encodes to the same bytes; helpers give SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from types import MappingProxyType
from typing import Final

#: Protocol counts per radian: 1 count = 1e-5 rad (rotor, link and deflection alike).
COUNTS_PER_RAD = 100_000
#: PWM duty is carried in units of 1e-4 (10000 = 100 %).
PWM_FULL_SCALE = 10_000


class MsgType(IntEnum):
    """Message type byte of the header."""

    TELEMETRY = 0x01
    CONFIG = 0x02
    CONFIG_REQUEST = 0x03
    CONFIG_WRITE = 0x04
    ACK = 0x05
    COMMAND = 0x06
    MOVE = 0x07
    STOP = 0x08
    CLEAR_FAULTS = 0x09
    HEARTBEAT = 0x0A
    SAVE_FLASH = 0x0B
    LOAD_FLASH = 0x0C
    INFO_REQUEST = 0x0D
    BOARD_INFO = 0x0E


class InputMode(IntEnum):
    """What the board's control loop follows."""

    IDLE = 0
    """Bridge off: the motor coasts, no current flows."""
    POSITION = 1
    """Position PID on counts towards the commanded position."""
    SINE_BOUNCE = 2
    """Position PID towards desired_position + amplitude * sin(2 pi t / period)."""
    TORQUE = 3
    """Current loop towards the commanded joint torque (K_T and gear ratio of the firmware)."""
    PWM = 4
    """Open loop: the PWM offset is the duty (the current limit still trips Overcurrent)."""


class Fault(IntFlag):
    """Latched faults, as a bit set in telemetry; cleared only by CLEAR_FAULTS."""

    NONE = 0
    OVERCURRENT = 1 << 0
    OVERTEMP = 1 << 1
    OVERVOLTAGE = 1 << 2
    MOTOR_STALL = 1 << 3
    EMERGENCY_STOP = 1 << 4
    WATCHDOG = 1 << 5
    """No command or heartbeat from the holder within the watchdog timeout."""
    FLASH_CORRUPT = 1 << 6
    """The flash config failed its version or checksum check at boot: defaults are in use."""


class MotorState(IntFlag):
    """Bits of the telemetry's motor_state word (the input mode sits in the low byte)."""

    ARMED = 1 << 8
    """MOVE accepted and no fault latched since."""
    BRIDGE_ON = 1 << 9
    """The power stage drives the motor."""
    CURRENT_LIMITED = 1 << 10
    """The current limiter clamped the voltage this period."""
    HELD = 1 << 11
    """A host holds the board (it sent MOVE and keeps the watchdog fed)."""


class ErrorCode(IntEnum):
    """Status byte of an ACK."""

    OK = 0
    OUT_OF_RANGE = 1
    """A config field is outside its range; the ACK names the field."""
    FAULT_LATCHED = 2
    """MOVE refused: clear the latched faults first."""
    NOT_HOLDER = 3
    """Another host holds the board; only it may command or reconfigure while armed."""
    FLASH_ERROR = 4
    """Writing or reading the flash failed."""
    FLASH_EMPTY = 5
    """LOAD_FLASH with nothing valid saved."""
    INCONSISTENT = 6
    """Fields are each in range but contradict each other (e.g. min_position >= max_position)."""

    def describe(self, field: str | None = None) -> str:
        """A sentence for operators; OUT_OF_RANGE of a known config ``field`` says what the
        field allows."""
        text = _ERROR_TEXT[self]
        limit = LIMIT_BY_NAME.get(field or "") if self is ErrorCode.OUT_OF_RANGE else None
        if limit is None:
            return text
        text = f"{text}: {limit.name} allows {limit.low}..{limit.high} {limit.unit}".rstrip()
        if limit.name == "current_limit_ma":
            # The wire's range spans every motor build; a board stops at its own motor's
            # rating, which it does not report.
            text += (
                ", and no more than the board's own motor is rated for "
                f"({DEFAULT_MOTOR_RATING_MA} mA on the default K_T 0.3 Nm/A build)"
            )
        return text


#: The Current Limit rating of the default board's motor (K_T 0.3 Nm/A) [mA]; the wire's
#: range of ``current_limit_ma`` also covers boards built for a lower-K_T motor.
DEFAULT_MOTOR_RATING_MA: Final = 20_000

_ERROR_TEXT = {
    ErrorCode.OK: "ok",
    ErrorCode.OUT_OF_RANGE: "value out of range",
    ErrorCode.FAULT_LATCHED: "a fault is latched; clear faults before MOVE",
    ErrorCode.NOT_HOLDER: "another host holds the board",
    ErrorCode.FLASH_ERROR: "flash write or read failed",
    ErrorCode.FLASH_EMPTY: "no valid config saved in flash",
    ErrorCode.INCONSISTENT: "fields contradict each other",
}


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One broadcast frame of board state (the panel's telemetry list)."""

    position: int
    """Rotor (motor shaft) position [counts]."""
    velocity: int
    """Rotor velocity [counts/s], filtered."""
    torque_mnm: int
    """Motor torque at the joint, K_T * N * current [mNm]."""
    pid_output: int
    """Position PID output [PWM units, 1e-4 duty]."""
    pid_error: int
    """Position PID error, target - position [counts]."""
    current_ma: int
    """Filtered motor current [mA]."""
    temp_c: float
    """Winding temperature [deg C]."""
    v_supply_mv: int
    """Supply voltage [mV]."""
    faults: int
    """Latched faults, a ``Fault`` bit set."""
    analog_a: int
    """Raw ADC channel A (12 bit)."""
    analog_b: int
    """Raw ADC channel B (12 bit)."""
    deflection: int
    """Spring deflection q_e [counts], after the firmware's deflection offset."""
    quick_speed: int
    """Unfiltered rotor speed from the last two samples [counts/s]."""
    motor_state: int
    """``MotorState`` bits ORed with the input mode in the low byte."""
    real_current_ma: int
    """Raw sampled phase current [mA]."""
    relative_pos: int
    """position - absolute_zero [counts]."""
    target_pos: int
    """Target the PID follows this period, after limits [counts]."""
    temp_targ_pos: int
    """Intermediate target of the input mode (e.g. the sine) before clamping [counts]."""
    req_targ_pos: int
    """Last position requested by the host [counts]."""
    twin_pos: int
    """Link (joint) position, the other side of the spring [counts]."""
    pwm: int
    """Applied duty [1e-4]."""
    last_cmd_seq: int
    """Sequence number of the last COMMAND applied (0 when none)."""
    rx_malformed: int
    """Datagrams the board rejected as malformed since boot."""
    rx_stale: int
    """Commands the board dropped as stale or duplicate since boot."""

    @property
    def mode(self) -> InputMode:
        """The input mode the board runs."""
        return InputMode(self.motor_state & 0xFF)

    @property
    def fault_set(self) -> Fault:
        """Faults as flags."""
        return Fault(self.faults)

    @property
    def armed(self) -> bool:
        """True while the board accepts motion commands."""
        return bool(self.motor_state & MotorState.ARMED)

    @property
    def q_r_rad(self) -> float:
        """Rotor angle [rad]."""
        return self.position / COUNTS_PER_RAD

    @property
    def q_l_rad(self) -> float:
        """Link angle [rad]."""
        return self.twin_pos / COUNTS_PER_RAD

    @property
    def q_e_rad(self) -> float:
        """Spring deflection [rad]."""
        return self.deflection / COUNTS_PER_RAD

    @property
    def current_a(self) -> float:
        """Motor current [A]."""
        return self.current_ma / 1000.0

    @property
    def v_supply_v(self) -> float:
        """Supply voltage [V]."""
        return self.v_supply_mv / 1000.0


@dataclass(frozen=True, slots=True)
class FieldLimit:
    """The allowed range of one config field."""

    name: str
    low: int
    high: int
    unit: str
    doc: str


@dataclass(frozen=True, slots=True)
class BoardConfig:
    """The board's configuration (the panel's "Configuration" block and the firmware limits)."""

    enable_bcast: int = 1
    """1: broadcast telemetry every bcast_period; 0: silent."""
    input_mode: int = InputMode.IDLE
    """Input mode after MOVE (an ``InputMode``); COMMAND may change it."""
    bcast_period: int = 2
    """Telemetry period [half-ms]: 1 is 2 kHz, 2 is 1 kHz."""
    current_limit_ma: int = 12_000
    """Current limit [mA]; the closed-loop modes clamp to it, 1.25x of it trips Overcurrent."""
    absolute_zero: int = 0
    """Position that reads as relative_pos 0 [counts]."""
    min_position: int = -3_000_000
    """Lowest position target the board accepts [counts]."""
    max_position: int = 3_000_000
    """Highest position target the board accepts [counts]."""
    pos_p_gain: int = 100_000
    """P gain [1e-6 PWM units per count]."""
    pos_i_gain: int = 0
    """I gain [1e-6 PWM units per count-second]."""
    pos_d_gain: int = 0
    """D gain [1e-6 PWM units per count/s]."""
    pwm_offset: int = 0
    """Added to the PID output; in PWM mode, the duty [1e-4]."""
    desired_position: int = 0
    """Position target of POSITION mode and centre of SINE_BOUNCE [counts]."""
    watchdog_ms: int = 100
    """Disarm when the holder sends nothing for this long [ms]."""
    sine_amplitude: int = 200_000
    """SINE_BOUNCE amplitude [counts]."""
    sine_period_ms: int = 1_000
    """SINE_BOUNCE period [ms]."""
    overtemp_c: int = 90
    """Winding temperature that trips Overtemp [deg C]."""
    overvoltage_mv: int = 30_000
    """Supply voltage that trips Overvoltage [mV]."""
    stall_ms: int = 500
    """Time at >= 90 % of the current limit with the rotor still that trips Motor Stall [ms]."""

    def validate(self) -> tuple[int, str | None, str]:
        """Check every field; return (ErrorCode, offending field or None, explanation)."""
        for limit in CONFIG_LIMITS:
            value = getattr(self, limit.name)
            if not isinstance(value, int) or not limit.low <= value <= limit.high:
                return (
                    ErrorCode.OUT_OF_RANGE,
                    limit.name,
                    f"{limit.name}={value!r} is outside [{limit.low}, {limit.high}] {limit.unit}",
                )
        if self.min_position >= self.max_position:
            return (
                ErrorCode.INCONSISTENT,
                "min_position",
                f"min_position {self.min_position} must be below max_position {self.max_position}",
            )
        if not self.min_position <= self.desired_position <= self.max_position:
            return (
                ErrorCode.INCONSISTENT,
                "desired_position",
                f"desired_position {self.desired_position} must lie in "
                f"[{self.min_position}, {self.max_position}]",
            )
        return ErrorCode.OK, None, "ok"


_I32 = 2**31 - 1
#: Ranges of every config field, in the order of the wire layout.
CONFIG_LIMITS: tuple[FieldLimit, ...] = (
    FieldLimit("enable_bcast", 0, 1, "", "broadcast telemetry"),
    FieldLimit("input_mode", 0, max(InputMode), "", "input mode after MOVE"),
    FieldLimit("bcast_period", 1, 2000, "half-ms", "telemetry period"),
    FieldLimit("current_limit_ma", 100, 43_000, "mA", "current limit"),
    FieldLimit("absolute_zero", -_I32, _I32, "counts", "zero of relative_pos"),
    FieldLimit("min_position", -50_000_000, 50_000_000, "counts", "lowest target"),
    FieldLimit("max_position", -50_000_000, 50_000_000, "counts", "highest target"),
    FieldLimit("pos_p_gain", 0, 100_000_000, "1e-6 pwm/count", "P gain"),
    FieldLimit("pos_i_gain", 0, 100_000_000, "1e-6 pwm/(count s)", "I gain"),
    FieldLimit("pos_d_gain", 0, 100_000_000, "1e-6 pwm/(count/s)", "D gain"),
    FieldLimit("pwm_offset", -PWM_FULL_SCALE, PWM_FULL_SCALE, "1e-4 duty", "PWM offset"),
    FieldLimit("desired_position", -50_000_000, 50_000_000, "counts", "position target"),
    FieldLimit("watchdog_ms", 10, 10_000, "ms", "command watchdog timeout"),
    FieldLimit("sine_amplitude", 0, 10_000_000, "counts", "sine bounce amplitude"),
    FieldLimit("sine_period_ms", 50, 60_000, "ms", "sine bounce period"),
    FieldLimit("overtemp_c", 30, 150, "C", "overtemp trip"),
    FieldLimit("overvoltage_mv", 12_000, 60_000, "mV", "overvoltage trip"),
    FieldLimit("stall_ms", 20, 10_000, "ms", "stall trip time"),
)
assert [f.name for f in fields(BoardConfig)] == [lim.name for lim in CONFIG_LIMITS]
#: Each BoardConfig field's range, by field name.
LIMIT_BY_NAME: Final = MappingProxyType({lim.name: lim for lim in CONFIG_LIMITS})


@dataclass(frozen=True, slots=True)
class ConfigRequest:
    """Ask the board for its config; it answers with CONFIG carrying the same request_id."""

    request_id: int


@dataclass(frozen=True, slots=True)
class ConfigReport:
    """The board's config, in answer to CONFIG_REQUEST (request_id 0 when unsolicited)."""

    request_id: int
    config: BoardConfig


@dataclass(frozen=True, slots=True)
class ConfigWrite:
    """Replace the board's whole config; answered by ACK (refused writes change nothing)."""

    request_id: int
    config: BoardConfig


@dataclass(frozen=True, slots=True)
class Ack:
    """The board's answer to a request: status is an ``ErrorCode``."""

    request_id: int
    for_type: int
    """The ``MsgType`` acknowledged."""
    status: int
    field_index: int
    """Index into CONFIG_LIMITS of the refused field, 255 when none."""

    @property
    def field_name(self) -> str | None:
        """Name of the refused config field, if any."""
        if self.field_index < len(CONFIG_LIMITS):
            return CONFIG_LIMITS[self.field_index].name
        return None


@dataclass(frozen=True, slots=True)
class Command:
    """A setpoint: applied only while armed, from the holder, and when newer than the last."""

    mode: int
    """``InputMode`` to run."""
    position: int
    """Position target [counts] (POSITION mode; centre in SINE_BOUNCE)."""
    torque_nm: float
    """Joint torque target [Nm] (TORQUE mode)."""
    pwm_offset: int
    """Duty offset [1e-4] (added to the PID; the duty itself in PWM mode)."""


@dataclass(frozen=True, slots=True)
class Request:
    """A request without arguments (MOVE, STOP, CLEAR_FAULTS, SAVE_FLASH, LOAD_FLASH,
    INFO_REQUEST), answered by ACK (INFO_REQUEST by BOARD_INFO)."""

    kind: int
    """Its ``MsgType``."""
    request_id: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Keeps any sender's telemetry subscription alive; with ``hold`` set, from the host that
    armed the board, it also feeds the watchdog."""

    hold: bool = False
    """True only while the sender holds the board: a host that released it (or only listens)
    from the same address must not keep the motor armed."""


@dataclass(frozen=True, slots=True)
class BoardInfo:
    """Identity of a board, in answer to INFO_REQUEST."""

    request_id: int
    name: str
    """Board name, e.g. "Hip" or "Knee" (ASCII, at most 16 bytes)."""
    firmware_version: int
    counts_per_rad: int


Message = (
    Telemetry
    | ConfigRequest
    | ConfigReport
    | ConfigWrite
    | Ack
    | Command
    | Request
    | Heartbeat
    | BoardInfo
)

#: Request kinds carried by ``Request`` (no payload but the request id).
REQUEST_KINDS = frozenset(
    {
        MsgType.MOVE,
        MsgType.STOP,
        MsgType.CLEAR_FAULTS,
        MsgType.SAVE_FLASH,
        MsgType.LOAD_FLASH,
        MsgType.INFO_REQUEST,
    }
)


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded datagram: header fields and the message it carries."""

    board_id: int
    seq: int
    timestamp_us: int
    """Sender's clock [us]: the board's for board messages, the host's for host messages."""
    message: Message
