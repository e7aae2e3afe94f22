"""One operator at a time: who may move the boards, and what happens when that changes.

Any number of browsers watch; one session holds control. Taking control from another
session must be explicit (``force``), and the previous operator is told. Whenever the
operator changes or leaves, ``on_change`` runs so the console can stop holding the boards:
a board is never kept armed on behalf of an operator who is gone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from console.errors import ControlError


@dataclass(frozen=True, slots=True)
class ControlChange:
    """A change of operator."""

    previous: str | None
    """Session that held control before (None: nobody)."""
    current: str | None
    """Session that holds it now (None: nobody)."""
    reason: str
    """Why, for the people watching, e.g. ``taken over by s-3f2a``."""


class OperatorControl:
    """The operator seat, owned by the app (not a module global)."""

    def __init__(self, on_change: Callable[[ControlChange], None]) -> None:
        self._operator: str | None = None
        self._on_change = on_change

    @property
    def operator(self) -> str | None:
        """The session in control, or None."""
        return self._operator

    def is_operator(self, session: str) -> bool:
        """True when ``session`` holds control."""
        return self._operator is not None and self._operator == session

    def require(self, session: str, action: str) -> None:
        """Raise ``ControlError`` unless ``session`` is the operator."""
        if not self.is_operator(session):
            holder = f"{self._operator} is the operator" if self._operator else "nobody has control"
            raise ControlError(
                "NOT_OPERATOR", f"{action} needs control: take control first ({holder})"
            )

    def take(self, session: str, *, force: bool = False) -> ControlChange | None:
        """Make ``session`` the operator; refused without ``force`` if someone else is."""
        previous = self._operator
        if previous == session:
            return None
        if previous is not None and not force:
            raise ControlError(
                "CONTROL_HELD",
                f"{previous} is the operator; take over explicitly (force) to replace them",
            )
        reason = f"taken over by {session}" if previous else f"{session} took control"
        return self._set(session, reason)

    def release(self, session: str, reason: str | None = None) -> ControlChange | None:
        """Give up control if ``session`` has it (no-op otherwise)."""
        if not self.is_operator(session):
            return None
        return self._set(None, reason or f"{session} released control")

    def _set(self, session: str | None, reason: str) -> ControlChange:
        change = ControlChange(self._operator, session, reason)
        self._operator = session
        self._on_change(change)
        return change
