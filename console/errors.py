"""The console's exception family, rooted in the project-wide ``JimiError``.

Every refusal the console reports to a browser carries a machine-readable ``code``, the
offending ``field`` when there is one, and where the refusal came from (the console's own
checks or the board's ACK), so that the page can show the board's error as the board said it.
"""

from __future__ import annotations

from drivers.errors import JimiError


class ConsoleError(JimiError):
    """A request the console refused or could not carry out."""

    def __init__(
        self, code: str, message: str, *, field: str | None = None, source: str = "console"
    ) -> None:
        super().__init__(message)
        self.code = code
        """Short upper-case name, e.g. ``OUT_OF_RANGE``, ``NOT_OPERATOR``, ``NOT_HOLDER``."""
        self.field = field
        """The config field at fault, if any."""
        self.source = source
        """``console`` (checked here) or ``board`` (the board's ACK)."""

    def to_json(self) -> dict[str, str | None]:
        """The error as the websocket and HTTP APIs report it."""
        return {
            "code": self.code,
            "field": self.field,
            "message": str(self),
            "source": self.source,
        }


class MessageError(ConsoleError):
    """A websocket message that is not valid JSON or does not follow console/messages.py."""

    def __init__(self, message: str, *, code: str = "BAD_MESSAGE", field: str | None = None):
        super().__init__(code, message, field=field)


class ConfigFileError(ConsoleError):
    """A board config (from a file or a message) that does not parse or is out of range."""


class ControlError(ConsoleError):
    """An operator-only action from a viewer, or a takeover that was not asked for."""


class UnknownBoardError(ConsoleError):
    """A request naming a board the console does not know."""

    def __init__(self, name: str, known: list[str]) -> None:
        super().__init__("UNKNOWN_BOARD", f"no board named {name!r} (boards: {', '.join(known)})")
