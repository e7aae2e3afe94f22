"""The robot model's exception family, part of the backend room's ``BackendError`` family."""

from __future__ import annotations

from backend.errors import BackendError


class RobotModelError(BackendError):
    """A robot description, scenario or dynamics query is invalid; the message says why."""
