"""The balance controller's exception family, part of the backend room's ``BackendError`` family."""

from __future__ import annotations

from backend.errors import BackendError


class BalanceError(BackendError):
    """A gait command, gain set or estimator input is invalid; the message says why."""
