"""The observer's exception, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class ObserverError(JimiError):
    """Observer parameters, a parameter file or an observer input is invalid; says why."""
