"""Telemetry datagrams straight from a tuple of field values: the broadcast's fast path.

A board broadcasts a frame every period to every subscriber, so building a 24-field frozen
``Telemetry`` and a ``Packet`` for ``drivers.protocol.encode`` would be most of the cost of an
emulated control tick. ``pack_telemetry`` writes the same bytes from the field values in one
``struct`` call, with the codec's own layouts (``HEADER``, ``TELEMETRY``, ``CRC``), so the
format is still defined once, in drivers/. It refuses (``None``) whatever ``encode`` would
refuse, and the caller falls back to the codec for it.
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import Final

from drivers.messages import MsgType
from drivers.protocol import CRC, HEADER, MAGIC, TELEMETRY, VERSION

#: Header and payload in one layout ("<" has no padding, so it is their concatenation).
_FRAME: Final = struct.Struct(HEADER.format + TELEMETRY.format.lstrip("<"))
_TYPE: Final = int(MsgType.TELEMETRY)
_SIZE: Final = TELEMETRY.size
_TEMP_INDEX: Final = 6
"""Position of ``temp_c`` among the fields (the only float)."""


def pack_telemetry(
    board_id: int, seq: int, timestamp_us: int, values: tuple[int | float, ...]
) -> bytes | None:
    """The datagram ``encode(Packet(board_id, seq, timestamp_us, Telemetry(*values)))``.

    ``values`` are the ``Telemetry`` fields in order. Returns None where ``encode`` would
    raise (a field outside its wire type, a non-finite temperature).
    """
    if not math.isfinite(values[_TEMP_INDEX]):
        return None
    try:
        body = _FRAME.pack(MAGIC, VERSION, _TYPE, board_id, 0, _SIZE, seq, timestamp_us, *values)
    except struct.error:
        return None
    return body + CRC.pack(zlib.crc32(body))
