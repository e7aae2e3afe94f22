"""The robot model's exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class RobotModelError(JimiError):
    """A robot description, scenario or dynamics query is invalid; the message says why."""
