"""The wire codec of docs/protocol.md: pure, synchronous, bytes to frozen values and back.

The emulated firmware and the driver both use this module, so they cannot drift apart.
Every rule of the format is checked on decode and a violation raises ``ProtocolError``
with the rule broken (``reason``) and what was expected.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import fields
from operator import attrgetter
from typing import Final

from drivers.errors import ProtocolError, ProtocolReason
from drivers.frozen import quick_constructor
from drivers.messages import (
    REQUEST_KINDS,
    Ack,
    BoardConfig,
    BoardInfo,
    Command,
    ConfigReport,
    ConfigRequest,
    ConfigWrite,
    Fault,
    Heartbeat,
    InputMode,
    Message,
    MsgType,
    Packet,
    Request,
    Telemetry,
)

MAGIC: Final = b"JM"
VERSION: Final = 1
HEADER: Final = struct.Struct("<2sBBBBHIQ")
"""magic, version, msg_type, board_id, flags, payload_len, seq, timestamp_us."""
CRC: Final = struct.Struct("<I")
OVERHEAD: Final = HEADER.size + CRC.size
MAX_DATAGRAM: Final = 512
U32: Final = 0xFFFFFFFF

TELEMETRY: Final = struct.Struct("<iiiiiifiHHHiiHiiiiiihIII")
CONFIG: Final = struct.Struct("<BBHIiiiiiihiHiIBIH")
COMMAND: Final = struct.Struct("<BBhif")
REQUEST_ID: Final = struct.Struct("<I")
ACK: Final = struct.Struct("<IBBBB")
BOARD_INFO: Final = struct.Struct("<I16sHI")
HEARTBEAT: Final = struct.Struct("<BBH")
"""hold flag (0 or 1), two reserved bytes."""
CONFIG_WITH_ID: Final = struct.Struct("<I" + CONFIG.format[1:])

_PAYLOAD_SIZE: Final[dict[int, int]] = {
    MsgType.TELEMETRY: TELEMETRY.size,
    MsgType.CONFIG: CONFIG_WITH_ID.size,
    MsgType.CONFIG_REQUEST: REQUEST_ID.size,
    MsgType.CONFIG_WRITE: CONFIG_WITH_ID.size,
    MsgType.ACK: ACK.size,
    MsgType.COMMAND: COMMAND.size,
    MsgType.HEARTBEAT: HEARTBEAT.size,
    MsgType.BOARD_INFO: BOARD_INFO.size,
    **{kind: REQUEST_ID.size for kind in REQUEST_KINDS},
}
#: Messages a board sends; the rest are sent by hosts.
BOARD_TO_HOST: Final = frozenset(
    {MsgType.TELEMETRY, MsgType.CONFIG, MsgType.ACK, MsgType.BOARD_INFO}
)
_KNOWN_FAULTS: Final = int(
    Fault.OVERCURRENT
    | Fault.OVERTEMP
    | Fault.OVERVOLTAGE
    | Fault.MOTOR_STALL
    | Fault.EMERGENCY_STOP
    | Fault.WATCHDOG
    | Fault.FLASH_CORRUPT
)
_MODES: Final = frozenset(int(m) for m in InputMode)
# attrgetter builds the field tuples in C: dataclasses.astuple deep-copies and costs ~40 us.
_TELEMETRY_VALUES: Final = attrgetter(*(f.name for f in fields(Telemetry)))
_CONFIG_VALUES: Final = attrgetter(*(f.name for f in fields(BoardConfig)))


def message_type(message: Message) -> MsgType:
    """The header type byte for a message value."""
    if isinstance(message, Request):
        return MsgType(message.kind)
    return _TYPE_OF[type(message)]


_TYPE_OF: Final[dict[type, MsgType]] = {
    Telemetry: MsgType.TELEMETRY,
    ConfigReport: MsgType.CONFIG,
    ConfigRequest: MsgType.CONFIG_REQUEST,
    ConfigWrite: MsgType.CONFIG_WRITE,
    Ack: MsgType.ACK,
    Command: MsgType.COMMAND,
    Heartbeat: MsgType.HEARTBEAT,
    BoardInfo: MsgType.BOARD_INFO,
}


def _payload(message: Message) -> bytes:
    if isinstance(message, Telemetry):
        if not math.isfinite(message.temp_c):
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"temp_c must be finite, got {message.temp_c}"
            )
        return TELEMETRY.pack(*_TELEMETRY_VALUES(message))
    if isinstance(message, (ConfigReport, ConfigWrite)):
        return CONFIG_WITH_ID.pack(message.request_id, *_CONFIG_VALUES(message.config))
    if isinstance(message, Command):
        if not math.isfinite(message.torque_nm):
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"torque_nm must be finite, got {message.torque_nm}"
            )
        return COMMAND.pack(
            message.mode, 0, message.pwm_offset, message.position, message.torque_nm
        )
    if isinstance(message, (ConfigRequest, Request)):
        return REQUEST_ID.pack(message.request_id)
    if isinstance(message, Ack):
        return ACK.pack(
            message.request_id, message.for_type, message.status, message.field_index, 0
        )
    if isinstance(message, Heartbeat):
        return HEARTBEAT.pack(1 if message.hold else 0, 0, 0)
    if isinstance(message, BoardInfo):
        name = message.name.encode("ascii")
        if len(name) > 16:
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"board name {message.name!r} exceeds 16 bytes"
            )
        return BOARD_INFO.pack(
            message.request_id, name, message.firmware_version, message.counts_per_rad
        )
    raise ProtocolError(ProtocolReason.UNKNOWN_TYPE, f"cannot encode {type(message).__name__}")


def encode(packet: Packet) -> bytes:
    """Serialise a packet: header, payload, CRC-32 of both. Raises ProtocolError on bad values."""
    message = packet.message
    kind = message_type(message)
    try:
        payload = _payload(message)
        head = HEADER.pack(
            MAGIC, VERSION, kind, packet.board_id, 0, len(payload), packet.seq, packet.timestamp_us
        )
    except (struct.error, UnicodeEncodeError) as err:
        raise ProtocolError(
            ProtocolReason.BAD_VALUE, f"{kind.name} does not fit the wire layout: {err}"
        ) from err
    body = head + payload
    return body + CRC.pack(zlib.crc32(body))


# Made once per datagram: the quick constructors (drivers.frozen) build them.
_new_packet = quick_constructor(Packet)
_new_telemetry = quick_constructor(Telemetry)


def decode(data: bytes, *, from_board: bool | None = None) -> Packet:
    """Parse one datagram, checking every rule; ``from_board`` checks the direction.

    Raises ProtocolError naming the rule broken; never any other exception.
    """
    n = len(data)
    if n < OVERHEAD:
        raise ProtocolError(
            ProtocolReason.TOO_SHORT,
            f"datagram of {n} bytes is shorter than the {OVERHEAD}-byte minimum",
        )
    if n > MAX_DATAGRAM:
        raise ProtocolError(
            ProtocolReason.BAD_LENGTH,
            f"datagram of {n} bytes exceeds the {MAX_DATAGRAM}-byte maximum",
        )
    magic, version, kind, board_id, flags, length, seq, ts = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(ProtocolReason.BAD_MAGIC, f"magic {magic!r} is not {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(
            ProtocolReason.BAD_VERSION,
            f"protocol version {version} is not supported (only {VERSION})",
        )
    if length != n - OVERHEAD:
        raise ProtocolError(
            ProtocolReason.BAD_LENGTH,
            f"header says {length} payload bytes but the datagram carries {n - OVERHEAD}",
        )
    (crc,) = CRC.unpack_from(data, n - CRC.size)
    if crc != zlib.crc32(memoryview(data)[: n - CRC.size]):
        raise ProtocolError(ProtocolReason.BAD_CHECKSUM, "CRC-32 does not match the contents")
    expected = _PAYLOAD_SIZE.get(kind)
    if expected is None:
        raise ProtocolError(ProtocolReason.UNKNOWN_TYPE, f"message type 0x{kind:02x} is unknown")
    if flags != 0:
        raise ProtocolError(ProtocolReason.BAD_FLAGS, f"flags byte must be 0, got 0x{flags:02x}")
    if length != expected:
        raise ProtocolError(
            ProtocolReason.BAD_LENGTH,
            f"{MsgType(kind).name} payload must be {expected} bytes, got {length}",
        )
    if from_board is not None and (kind in BOARD_TO_HOST) != from_board:
        side = "a host" if from_board else "a board"
        raise ProtocolError(
            ProtocolReason.WRONG_DIRECTION, f"{MsgType(kind).name} is only sent by {side}"
        )
    return _new_packet(board_id, seq, ts, _decode_payload(kind, data, HEADER.size))


def _decode_payload(kind: int, data: bytes, at: int) -> Message:
    if kind == MsgType.TELEMETRY:
        values = TELEMETRY.unpack_from(data, at)
        tel = _new_telemetry(*values)
        if not math.isfinite(tel.temp_c):
            raise ProtocolError(ProtocolReason.BAD_VALUE, f"temp_c {tel.temp_c} is not finite")
        if tel.faults & ~_KNOWN_FAULTS:
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"faults 0x{tel.faults:04x} sets undefined bits"
            )
        if tel.motor_state & 0xFF not in _MODES:
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"motor_state mode {tel.motor_state & 0xFF} is undefined"
            )
        return tel
    if kind in (MsgType.CONFIG, MsgType.CONFIG_WRITE):
        values = CONFIG_WITH_ID.unpack_from(data, at)
        request_id, config = values[0], BoardConfig(*values[1:])
        if kind == MsgType.CONFIG:
            return ConfigReport(request_id, config)
        return ConfigWrite(request_id, config)
    if kind == MsgType.COMMAND:
        mode, flags, pwm, position, torque = COMMAND.unpack_from(data, at)
        if mode not in _MODES:
            raise ProtocolError(
                ProtocolReason.BAD_VALUE,
                f"command mode {mode} is undefined (allowed {sorted(_MODES)})",
            )
        if flags != 0:
            raise ProtocolError(ProtocolReason.BAD_FLAGS, f"command flags must be 0, got {flags}")
        if not math.isfinite(torque):
            raise ProtocolError(ProtocolReason.BAD_VALUE, f"command torque {torque} is not finite")
        return Command(mode, position, torque, pwm)
    if kind == MsgType.CONFIG_REQUEST:
        return ConfigRequest(REQUEST_ID.unpack_from(data, at)[0])
    if kind == MsgType.ACK:
        request_id, for_type, status, field_index, reserved = ACK.unpack_from(data, at)
        if reserved != 0:
            raise ProtocolError(
                ProtocolReason.BAD_FLAGS, f"ACK reserved byte must be 0, got {reserved}"
            )
        return Ack(request_id, for_type, status, field_index)
    if kind == MsgType.HEARTBEAT:
        hold, reserved_a, reserved_b = HEARTBEAT.unpack_from(data, at)
        if hold > 1:
            raise ProtocolError(
                ProtocolReason.BAD_VALUE, f"heartbeat hold must be 0 or 1, got {hold}"
            )
        if reserved_a or reserved_b:
            raise ProtocolError(ProtocolReason.BAD_FLAGS, "heartbeat reserved bytes must be 0")
        return Heartbeat(hold == 1)
    if kind == MsgType.BOARD_INFO:
        request_id, raw_name, fw, cpr = BOARD_INFO.unpack_from(data, at)
        name_bytes = raw_name.rstrip(b"\0")
        if not name_bytes.isascii() or b"\0" in name_bytes:
            raise ProtocolError(ProtocolReason.BAD_VALUE, "board name must be NUL-padded ASCII")
        return BoardInfo(request_id, name_bytes.decode("ascii"), fw, cpr)
    # Every other known type is a request carrying only its id.
    return Request(kind, REQUEST_ID.unpack_from(data, at)[0])


def seq_newer(seq: int, than: int) -> bool:
    """Serial-number arithmetic on u32 (RFC 1982): is ``seq`` after ``than``?"""
    diff = (seq - than) & U32
    return 0 < diff < 0x80000000
