"""The balance controller's exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class BalanceError(JimiError):
    """A gait command, gain set or estimator input is invalid; the message says why."""
