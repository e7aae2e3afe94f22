"""The controllers' exception family, part of the backend room's ``BackendError`` family."""

from __future__ import annotations

from backend.errors import BackendError


class ControlError(BackendError):
    """A trajectory, gain set or control query is invalid; the message says why."""
