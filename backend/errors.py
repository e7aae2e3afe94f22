"""The backend room's own exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class BackendError(JimiError):
    """Anything the backend room refuses or cannot do: each part (dataflow, observer, control,
    robot, balance, tuning, the physical models) has its own subclass; this one is also raised
    directly by the backend's own machinery (e.g. starting a child process)."""
