"""The websocket schema: every message a browser may send, and the shapes the server sends.

Browser to server: a JSON object with ``type`` and an optional ``id`` (an integer or a short
string, echoed in the reply). ``parse_client_message`` turns the text into one of the frozen
dataclasses below or raises ``MessageError``; the connection loop answers that error with a
``reply`` of ``ok: false`` and carries on, so a bad message changes nothing.

Server to browser (built by the ``*_message`` functions so their shape lives here too):
``welcome``, ``control``, ``reply``, ``config``, ``observer_params``, ``telemetry``, ``flows``,
``notice``, ``hop``, ``hop_report``.
"""

from __future__ import annotations

import json
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from types import MappingProxyType
from typing import Any, Final

from console.config_json import config_from_json
from console.errors import ConfigFileError, ConsoleError, MessageError
from console.jog import MAX_JOG_AXES, MAX_LEASE
from console.observer import MODES as OBSERVER_MODES
from console.setpoints import MAX_TORQUE_NM
from drivers.messages import BoardConfig, InputMode

#: Bumped when a message changes shape.
SCHEMA_VERSION: Final = 1
#: The largest websocket text message accepted (a config write is under 1 kB).
MAX_MESSAGE_BYTES: Final = 16 * 1024
_MAX_ID_CHARS: Final = 64
#: What a float key allows, where its handler has one fixed range (told when it is NaN or inf).
_FLOAT_RANGES: Final = MappingProxyType(
    {"torque_nm": f"a number in [-{MAX_TORQUE_NM:g}, {MAX_TORQUE_NM:g}] Nm"}
)

RequestId = int | str | None


@dataclass(frozen=True, slots=True)
class Ping:
    """Liveness check; answered by a ``reply`` with ok."""

    id: RequestId = None


@dataclass(frozen=True, slots=True)
class TakeControl:
    """Become the operator; ``force`` takes over from another operator (who is told)."""

    id: RequestId = None
    force: bool = False


@dataclass(frozen=True, slots=True)
class ReleaseControl:
    """Stop being the operator (the boards this console held are released)."""

    id: RequestId = None


@dataclass(frozen=True, slots=True)
class RequestConfig:
    """Ask the board for its config (anyone); the answer is also broadcast as ``config``."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class WriteConfig:
    """Replace the board's whole config (operator only); ``config`` has every field.

    The config is parsed and range-checked on arrival (``config_from_json``), so a write
    that reaches a board already passed the same limits the board applies.
    """

    board: str
    config: BoardConfig
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class Move:
    """Arm the board and hold it (operator only)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class Stop:
    """Emergency stop (anyone); ``board`` None stops every board."""

    board: str | None = None
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class ClearFaults:
    """Clear latched faults (operator only)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class SaveFlash:
    """Make the board store its config in flash (operator only)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class LoadFlash:
    """Make the board apply the config stored in flash (operator only)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class SendCommand:
    """A setpoint for the armed board (operator only); ``mode`` is an InputMode name."""

    board: str
    mode: str
    position: int = 0
    torque_nm: float = 0.0
    pwm_offset: int = 0
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class ObserverParamsRequest:
    """Read the observer's belief of ``board`` (anyone)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class WriteObserverParams:
    """Replace some or all observer parameters of ``board`` (operator only).

    ``params`` maps ``ObserverParams`` names to numbers; names left out keep their value.
    The result is validated as a whole: a bad value is refused naming it and changes nothing.
    """

    board: str
    params: Mapping[str, Any]
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class UseEmulatorTruth:
    """Set the observer's belief of ``board`` to the embedded emulator's truth (operator only)."""

    board: str
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class ObserverMode:
    """The observer panel's Mode (operator only; the board must be held, MOVE first).

    ``mode``: ``hold`` (POSITION at the present rotor position), ``sine_bounce`` (SINE_BOUNCE
    about it), ``torque`` (the spring held at the deflection of ``torque_nm`` through the
    inverse of the hypocycloid curve, or at ``q_e`` when no torque is given: POSITION setpoints
    at 100 Hz that follow the link, until another mode, command, MOVE or STOP). ``joystick``
    sends nothing: it checks the board may be jogged and returns its jog limits; the page's
    ``jog`` messages then move its output desired position (console/jog.py).
    """

    board: str
    mode: str
    q_e: float | None = None
    torque_nm: float | None = None
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class Jog:
    """Jog the held boards with a deadman (operator only; console/jog.py).

    ``lease`` numbers one press of the deadman (a new, larger number per press); messages
    with ``deadman`` true renew it at the command rate and carry ``axes``, board name to a
    stick in [-1, 1] (fraction of the jog rate; + raises the position). ``deadman`` false
    releases: the boards hold their last setpoint. An ended lease never jogs again.
    """

    lease: int
    deadman: bool
    axes: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class HopStart:
    """Start the hop panel's run (operator only; console/hop_panel.py checks the values)."""

    speed_mps: float = 0.0
    """Forward speed command [m/s]."""
    seconds: float = 10.0
    """Duration; the run ends by itself after it [s]."""
    hop_height_m: float = 0.057
    """Rise of the centre of mass from lift-off to apex [m]."""
    id: RequestId = None


@dataclass(frozen=True, slots=True)
class HopStop:
    """Stop the hop panel's run at once; the boards are stopped as STOP does (operator only)."""

    id: RequestId = None


ClientMessage = (
    Ping
    | TakeControl
    | ReleaseControl
    | RequestConfig
    | WriteConfig
    | Move
    | Stop
    | ClearFaults
    | SaveFlash
    | LoadFlash
    | SendCommand
    | ObserverParamsRequest
    | WriteObserverParams
    | UseEmulatorTruth
    | ObserverMode
    | Jog
    | HopStart
    | HopStop
)

#: The ``type`` string of each browser message.
CLIENT_TYPES: Final[MappingProxyType[str, type[Any]]] = MappingProxyType(
    {
        "ping": Ping,
        "take_control": TakeControl,
        "release_control": ReleaseControl,
        "request_config": RequestConfig,
        "write_config": WriteConfig,
        "move": Move,
        "stop": Stop,
        "clear_faults": ClearFaults,
        "save_flash": SaveFlash,
        "load_flash": LoadFlash,
        "command": SendCommand,
        "observer_params": ObserverParamsRequest,
        "write_observer_params": WriteObserverParams,
        "use_emulator_truth": UseEmulatorTruth,
        "observer_mode": ObserverMode,
        "jog": Jog,
        "hop_start": HopStart,
        "hop_stop": HopStop,
    }
)
TYPE_OF: Final = MappingProxyType({cls: name for name, cls in CLIENT_TYPES.items()})


def parse_client_message(text: str | bytes) -> ClientMessage:
    """Decode one browser message; ``MessageError`` says what is wrong (with the id if read)."""
    if isinstance(text, bytes):
        raise MessageError("binary websocket messages are not accepted; send JSON text")
    if len(text) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message of {len(text)} bytes; at most {MAX_MESSAGE_BYTES} accepted")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as err:
        raise MessageError(f"not JSON: {err}") from None
    if not isinstance(obj, dict):
        raise MessageError("a message must be a JSON object with a 'type'")
    kind = obj.get("type")
    cls = CLIENT_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError(
            f"unknown message type {kind!r}; known: {', '.join(CLIENT_TYPES)}",
            code="UNKNOWN_TYPE",
        )
    hints = typing.get_type_hints(cls)
    allowed = {f.name for f in fields(cls)}
    extra = sorted(set(obj) - allowed - {"type"})
    if extra:
        raise MessageError(
            f"{kind}: unexpected key(s) {', '.join(extra)}; "
            f"allowed: type, {', '.join(f.name for f in fields(cls))}",
            field=extra[0],
        )
    values: dict[str, Any] = {}
    for f in fields(cls):
        if f.name in obj:
            values[f.name] = _check(str(kind), f.name, obj[f.name], hints[f.name])
        elif f.default is MISSING and f.default_factory is MISSING:
            raise MessageError(f"{kind}: missing key {f.name!r}", field=f.name)
    if cls is ObserverMode:
        if values["mode"] not in OBSERVER_MODES:
            raise MessageError(
                f"{kind}: mode {values['mode']!r} is not one of {', '.join(OBSERVER_MODES)}",
                field="mode",
            )
    elif "mode" in values and values["mode"] not in InputMode.__members__:
        raise MessageError(
            f"{kind}: mode {values['mode']!r} is not one of {', '.join(InputMode.__members__)}",
            field="mode",
        )
    if cls is Jog:
        _check_jog(str(kind), values)
    message: ClientMessage = cls(**values)
    return message


def _check_jog(kind: str, values: dict[str, Any]) -> None:
    """A jog's lease is a positive 32-bit integer and each axis a number in [-1, 1]."""
    if not 1 <= values["lease"] <= MAX_LEASE:
        raise MessageError(f"{kind}: lease must be in [1, {MAX_LEASE}]", field="lease")
    axes = values.get("axes", {})
    if len(axes) > MAX_JOG_AXES:
        raise MessageError(f"{kind}: at most {MAX_JOG_AXES} axes", field="axes")
    checked: dict[str, float] = {}
    for board, stick in axes.items():
        # NaN and inf fail the range test too; bools are not numbers here.
        if type(stick) not in (int, float) or not -1.0 <= stick <= 1.0:
            raise MessageError(
                f"{kind}: axis {board[:40]!r} is {stick!r}; a stick is a number in [-1, 1]",
                field="axes",
            )
        checked[board] = float(stick)
    values["axes"] = MappingProxyType(checked)


def request_id_of(text: str | bytes) -> RequestId:
    """The ``id`` of a message that failed to parse, when it can still be read (for replies)."""
    try:
        obj = json.loads(text)
        rid = obj.get("id") if isinstance(obj, dict) else None
        checked: RequestId = _check("message", "id", rid, RequestId)
        return checked
    except (ValueError, TypeError, MessageError):
        return None


def _check(kind: str, name: str, value: Any, hint: Any) -> Any:
    """``value`` if it has the declared type, else ``MessageError`` naming the key."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for option in options:
        if option is type(None) and value is None:
            return None
        if option is bool and type(value) is bool:
            return value
        if option is int and type(value) is int:
            return value
        if option is float and type(value) in (int, float):
            if not math.isfinite(value):
                raise MessageError(
                    f"{kind}: {name!r} is {value}, not a finite number; "
                    f"allowed: {_FLOAT_RANGES.get(name, 'any finite number')}",
                    field=name,
                )
            return float(value)
        if option is str and isinstance(value, str):
            if name == "id" and len(value) > _MAX_ID_CHARS:
                raise MessageError(f"{kind}: id longer than {_MAX_ID_CHARS} characters", field=name)
            return value
        if option is BoardConfig:
            try:
                return config_from_json(value)
            except ConfigFileError as err:
                # The same refusal as a config file's (code and field kept), as a message error.
                raise MessageError(
                    f"{kind}: {name}: {err}", code=err.code, field=err.field
                ) from None
        if typing.get_origin(option) is Mapping and isinstance(value, dict):
            return MappingProxyType(dict(value))  # checked by its handler (names, values)
    wanted = " or ".join(getattr(o, "__name__", str(o)) for o in options)
    raise MessageError(f"{kind}: {name!r} must be {wanted}, got {type(value).__name__}", field=name)


# -- server to browser ------------------------------------------------------------------------


def reply_message(
    request: ClientMessage | None, rid: RequestId, result: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Success of a request (``result`` holds what it returned, if anything)."""
    kind = TYPE_OF.get(type(request)) if request is not None else None
    return {"type": "reply", "id": rid, "request": kind, "ok": True, "result": result or {}}


def error_message(
    request: ClientMessage | None, rid: RequestId, error: ConsoleError
) -> dict[str, Any]:
    """Refusal of a request: ``error`` has code, field, message and source (console/board)."""
    kind = TYPE_OF.get(type(request)) if request is not None else None
    return {"type": "reply", "id": rid, "request": kind, "ok": False, "error": error.to_json()}


def control_message(operator: str | None, you: str, reason: str = "") -> dict[str, Any]:
    """Who the operator is (None: nobody), as seen by session ``you``, and why it changed."""
    return {
        "type": "control",
        "operator": operator,
        "you": you,
        "you_are_operator": operator is not None and operator == you,
        "reason": reason,
    }


def notice_message(level: str, text: str) -> dict[str, Any]:
    """Something the operator should read (``level``: info, warning, error)."""
    return {"type": "notice", "level": level, "message": text}
