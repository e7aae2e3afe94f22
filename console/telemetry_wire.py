"""The binary frames of ``/ws``: telemetry and flow statistics as packed float64 rows.

A pushed message (``telemetry``, ``flows``: nested JSON objects) is split into its numbers
(numbers, booleans and nulls: one float64 each, null as NaN) and its texts (strings, lists
of strings, empty objects). Where each value goes in the object is the ``Layout``: sent
once as a JSON text message ``layout`` (and again only when the object's shape changes,
e.g. the first frame of a board, an observer fault appearing), so a frame carries only a
32-byte header, the float64 row and the few texts as a JSON list. The byte layout is in
docs/console-api.md ("Binary frames"); ``decode_frame`` rebuilds the message the page (and
a test) reads, exactly as the JSON it replaces.

The browser returns an 8-byte ``ack`` per frame it has shown; a session sends a new frame
only while fewer than ``WINDOW`` are unacknowledged, and keeps only the newest one waiting:
a browser that cannot keep up gets the latest values, and the ticks it missed are counted
(``skipped``, in every frame's header and in ``/api/browsers``).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, Final

import numpy as np

from console.errors import MessageError

#: Version of the byte layout (in every frame's header and ``layout`` message).
WIRE_VERSION: Final = 1
MAGIC: Final = b"JTLM"
ACK_MAGIC: Final = b"JACK"
#: magic, version, kind, layout id, frame sequence number, ticks skipped (this session,
#: this kind, in total), number count, text bytes, reserved: 32 bytes, so the float64 row
#: that follows is 8-byte aligned.
HEADER: Final = struct.Struct("<4sHHIIIIII")
#: An ack from the browser: magic ``JACK`` and the sequence number of the frame shown.
ACK: Final = struct.Struct("<4sI")
#: Frames a browser may have unacknowledged before the server holds the next one back.
WINDOW: Final = 2
#: The kinds of binary frame and the message ``type`` each rebuilds.
KINDS: Final = {"telemetry": 1, "flows": 2}
KIND_NAMES: Final = {code: name for name, code in KINDS.items()}
#: Number codes in a layout: a float, an integer (exact below 2^53) or a boolean (0 or 1);
#: NaN is null in each.
NUMBER, INTEGER, BOOLEAN = "f", "i", "b"

Path = tuple[str | int, ...]


@dataclass(frozen=True, slots=True)
class Layout:
    """Where each value of one message kind goes: the field table of its frames."""

    kind: str
    """``telemetry`` or ``flows``."""
    layout_id: int
    """Changes whenever the paths or codes do (1, 2, ... per console)."""
    numbers: tuple[Path, ...]
    """Path of each float64 of the row, in order (keys, or list indices)."""
    codes: str
    """One code per number: ``f`` a float, ``i`` an integer, ``b`` a boolean."""
    texts: tuple[Path, ...]
    """Path of each entry of the frame's JSON text list."""

    def to_json(self) -> dict[str, Any]:
        """The ``layout`` message that precedes the first frame of this layout."""
        return {
            "type": "layout",
            "version": WIRE_VERSION,
            "kind": self.kind,
            "layout": self.layout_id,
            "numbers": [list(p) for p in self.numbers],
            "codes": self.codes,
            "texts": [list(p) for p in self.texts],
        }


@dataclass(frozen=True, slots=True)
class Packed:
    """One message packed for every session: its layout and the bytes after the header."""

    layout: Layout
    layout_text: str
    """``layout.to_json()`` as JSON text (made once, sent to each session that needs it)."""
    count: int
    """Numbers in the row."""
    text_bytes: int
    body: bytes
    """The float64 row, then the UTF-8 JSON list of texts."""

    def frame(self, seq: int, skipped: int) -> bytes:
        """The binary frame for one session (its own sequence number and skip count)."""
        kind = KINDS[self.layout.kind]
        head = HEADER.pack(
            MAGIC, WIRE_VERSION, kind, self.layout.layout_id, seq, skipped,
            self.count, self.text_bytes, 0,
        )  # fmt: skip
        return head + self.body


class Packer:
    """Packs the messages of one kind; a new layout only when the message's shape changes."""

    def __init__(self, kind: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown frame kind {kind!r}; known: {', '.join(KINDS)}")
        self.kind = kind
        self._layout: Layout | None = None
        self._layout_text = ""
        self._shape: tuple[list[Any], str] = ([], "")
        self._next_id = 1

    def pack(self, message: Mapping[str, Any]) -> Packed:
        """``message`` (its ``type`` left out) as a layout and a body."""
        shape: list[Any] = []
        numbers: list[float] = []
        codes: list[str] = []
        texts: list[Any] = []
        body = {k: v for k, v in message.items() if k != "type"}
        _flatten(body, shape, numbers, codes, texts)
        # The shape (keys, list lengths, where texts go) and the codes decide the layout;
        # paths are only spelled out when they change (a few times per run).
        code_text = "".join(codes)
        layout = self._layout
        if layout is None or (shape, code_text) != self._shape:
            paths: list[tuple[Path, str, Any]] = []
            text_paths: list[tuple[Path, Any]] = []
            for key, value in body.items():
                _walk(value, (key,), paths, text_paths)
            layout = Layout(
                self.kind, self._next_id, tuple(p for p, _, _ in paths), code_text,
                tuple(p for p, _ in text_paths),
            )  # fmt: skip
            self._next_id += 1
            self._layout, self._layout_text = layout, json.dumps(layout.to_json())
            self._shape = (shape, code_text)
        row = np.asarray(numbers, dtype="<f8")
        text = json.dumps(texts, separators=(",", ":")).encode()
        return Packed(layout, self._layout_text, len(numbers), len(text), row.tobytes() + text)


#: Marks in a message's shape: an object begins, ends; a list of objects; a text.
_OPEN, _CLOSE, _LIST, _TEXT = object(), object(), object(), object()
_NAN: Final = math.nan


def _flatten(
    value: Any, shape: list[Any], numbers: list[float], codes: list[str], texts: list[Any]
) -> None:
    """``value``'s numbers, codes and texts in the order ``_walk`` gives their paths, and its
    shape (cheap to compare: no path is built)."""
    kind = type(value)
    if kind is dict and value:
        shape.append(_OPEN)
        for key, item in value.items():
            shape.append(key)
            _flatten(item, shape, numbers, codes, texts)
        shape.append(_CLOSE)
    elif kind is list and value and all(type(v) is dict for v in value):
        shape.append(_LIST)
        shape.append(len(value))
        for item in value:
            _flatten(item, shape, numbers, codes, texts)
    elif kind is float:
        numbers.append(value)
        codes.append(NUMBER)
    elif kind is int:
        numbers.append(value)
        codes.append(INTEGER)
    elif kind is bool:
        numbers.append(1.0 if value else 0.0)
        codes.append(BOOLEAN)
    elif value is None:
        numbers.append(_NAN)
        codes.append(NUMBER)
    elif isinstance(value, dict | list):
        # A subclass, an empty object or a list of plain values: as ``_walk`` sorts it.
        _flatten_slow(value, shape, numbers, codes, texts)
    elif isinstance(value, bool | int | float):
        _flatten_slow(value, shape, numbers, codes, texts)
    else:
        shape.append(_TEXT)
        texts.append(value)


def _flatten_slow(
    value: Any, shape: list[Any], numbers: list[float], codes: list[str], texts: list[Any]
) -> None:
    """``_flatten`` of what is not exactly a dict, list, float, int, bool or None."""
    found: list[tuple[Path, str, Any]] = []
    found_texts: list[tuple[Path, Any]] = []
    _walk(value, (), found, found_texts)
    shape.append(("slow", tuple(p for p, _, _ in found), tuple(p for p, _ in found_texts)))
    for _, code, item in found:
        numbers.append(_number(item))
        codes.append(code)
    texts.extend(item for _, item in found_texts)


def _walk(
    value: Any, path: Path, numbers: list[tuple[Path, str, Any]], texts: list[tuple[Path, Any]]
) -> None:
    if isinstance(value, dict) and value:
        for key, item in value.items():
            _walk(item, (*path, str(key)), numbers, texts)
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        for index, item in enumerate(value):
            _walk(item, (*path, index), numbers, texts)
    elif isinstance(value, bool):
        numbers.append((path, BOOLEAN, value))
    elif isinstance(value, int):
        numbers.append((path, INTEGER, value))
    elif value is None or isinstance(value, float):
        numbers.append((path, NUMBER, value))
    else:
        texts.append((path, value))


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def parse_ack(data: bytes) -> int:
    """The frame sequence number of a browser's ack, or ``MessageError`` saying the layout."""
    if len(data) != ACK.size or data[:4] != ACK_MAGIC:
        raise MessageError(
            f"binary messages from the browser are {ACK.size}-byte acks ('JACK' and a u32 "
            f"frame number); got {len(data)} bytes: send requests as JSON text"
        )
    seq: int = ACK.unpack(data)[1]
    return seq


def ack_bytes(seq: int) -> bytes:
    """The ack of frame ``seq`` (what the page sends back)."""
    return ACK.pack(ACK_MAGIC, seq)


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded binary frame: its header and the message it rebuilds."""

    kind: str
    layout_id: int
    seq: int
    skipped: int
    message: dict[str, Any]


def decode_frame(data: bytes, layouts: Mapping[str, Mapping[str, Any]]) -> Frame:
    """Rebuild the message of frame ``data`` with the ``layout`` messages received so far
    (kind -> the latest ``layout`` message of that kind). ``ValueError`` when it does not fit."""
    if len(data) < HEADER.size:
        raise ValueError(f"frame of {len(data)} bytes: shorter than its {HEADER.size}-byte header")
    magic, version, kind_code, layout_id, seq, skipped, count, text_bytes, _ = HEADER.unpack_from(
        data
    )
    if magic != MAGIC or version != WIRE_VERSION or kind_code not in KIND_NAMES:
        raise ValueError(f"not a telemetry frame: magic {magic!r}, version {version}")
    kind = KIND_NAMES[kind_code]
    layout = layouts.get(kind)
    if layout is None or layout["layout"] != layout_id:
        raise ValueError(f"{kind} frame of layout {layout_id} before its layout message")
    end = HEADER.size + 8 * count
    if len(data) != end + text_bytes or count != len(layout["numbers"]):
        raise ValueError(f"{kind} frame of {len(data)} bytes does not fit layout {layout_id}")
    row = np.frombuffer(data, "<f8", count, HEADER.size)
    texts = json.loads(data[end:].decode()) if text_bytes else []
    message: dict[str, Any] = {"type": kind}
    for path, code, value in zip(layout["numbers"], layout["codes"], row.tolist(), strict=True):
        decoded: Any = None if math.isnan(value) else value
        if decoded is not None and code == BOOLEAN:
            decoded = decoded != 0
        elif decoded is not None and code == INTEGER:
            decoded = int(decoded)
        _set(message, path, decoded)
    for path, value in zip(layout["texts"], texts, strict=True):
        _set(message, path, value)
    return Frame(kind, layout_id, seq, skipped, message)


def _set(root: dict[str, Any], path: Sequence[str | int], value: Any) -> None:
    node: Any = root
    for key, following in pairwise(path):
        if isinstance(node, list):
            while len(node) <= int(key):
                node.append(None)
        missing = node[key] is None if isinstance(node, list) else key not in node
        if missing:
            node[key] = [] if isinstance(following, int) else {}
        node = node[key]
    last = path[-1]
    if isinstance(node, list):
        while len(node) <= int(last):
            node.append(None)
    node[last] = value
