"""The drivers' exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

import asyncio
from enum import Enum


class JimiError(Exception):
    """Root of every error the JIMI console raises on purpose."""


class DriverError(JimiError):
    """Something went wrong talking to a board."""


class ProtocolReason(Enum):
    """Why a datagram was rejected; each reason has its own counter."""

    TOO_SHORT = "too_short"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_LENGTH = "bad_length"
    BAD_CHECKSUM = "bad_checksum"
    UNKNOWN_TYPE = "unknown_type"
    BAD_FLAGS = "bad_flags"
    BAD_VALUE = "bad_value"
    WRONG_DIRECTION = "wrong_direction"


class ProtocolError(DriverError):
    """A datagram or message violates docs/protocol.md; ``reason`` says which rule."""

    def __init__(self, reason: ProtocolReason, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class BoardRefused(DriverError):
    """The board answered a request with an error code (see ``drivers.protocol.ErrorCode``)."""

    def __init__(self, what: str, code: int, field: str | None, detail: str) -> None:
        where = f" (field {field})" if field else ""
        super().__init__(f"board refused {what}: {detail}{where}")
        self.code = code
        self.field = field


class BoardTimeout(DriverError, asyncio.TimeoutError):
    """A request got no answer after all retries."""
