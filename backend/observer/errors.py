"""The observer's exception, part of the backend room's ``BackendError`` family."""

from __future__ import annotations

from backend.errors import BackendError


class ObserverError(BackendError):
    """Observer parameters, a parameter file or an observer input is invalid; says why."""
