"""The emulator's exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class SimError(JimiError):
    """Something is wrong with how the emulator was set up or asked to run."""


class ParamsError(SimError):
    """A true-parameter file is unreadable or names a key or value that is not allowed."""


class FlashError(SimError):
    """A board's flash file could not be written, or holds no valid config."""


class ScenarioError(SimError):
    """An unknown scenario, or a board count the scenario cannot build."""
