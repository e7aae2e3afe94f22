"""The controllers' exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class ControlError(JimiError):
    """A trajectory, gain set or control query is invalid; the message says why."""
