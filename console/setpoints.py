"""Limits on every setpoint the console sends: in range of the board's config, within the
actuator's torque and PWM ranges, and never faster than the actuator can follow.

The board clamps targets again, but a console that forwards a 2^31-count target or a 1e38 Nm
torque is one bug away from a board that does not; so a setpoint outside these limits is
refused here with what was wrong and what is allowed, and nothing is sent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from backend.hyposea import HypoSeaParams
from console.errors import ConsoleError
from drivers.messages import COUNTS_PER_RAD, BoardConfig, InputMode

#: Max tested joint torque of the HypoSEA-v2 (seed 000) [Nm].
MAX_TORQUE_NM: Final = 65.0
#: PWM duty range [1e-4].
MAX_PWM: Final = 10_000
#: Max joint velocity of the HypoSEA-v2 (seed 000), at the rotor [counts/s].
MAX_ROTOR_COUNTS_PER_S: Final = 10.6 * HypoSeaParams().gear_ratio * COUNTS_PER_RAD
#: A position step may use at most this much time since the last one (so a pause does not
#: buy a jump), and at least this much (so two commands in one instant may still differ).
MAX_STEP_S: Final = 0.1
MIN_STEP_S: Final = 0.001


class SetpointError(ConsoleError):
    """A setpoint outside the limits (the message says which field and what is allowed)."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__("SETPOINT_LIMIT", message, field=field)


@dataclass(frozen=True, slots=True)
class _Last:
    position: int
    at_s: float


class SetpointGuard:
    """Checks each board's setpoints against its config and its previous setpoint."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._last: dict[str, _Last] = {}

    def armed(self, board: str, position: int) -> None:
        """The board was just armed at ``position``: steps are measured from there."""
        self._last[board] = _Last(position, self._clock())

    def check(
        self,
        board: str,
        config: BoardConfig | None,
        mode: InputMode,
        position: int,
        torque_nm: float,
        pwm_offset: int,
    ) -> None:
        """Raise SetpointError unless the setpoint is within limits; remember it if so."""
        if config is None:
            raise SetpointError(f"{board}: config not known yet; request it first", "board")
        if not config.min_position <= position <= config.max_position:
            raise SetpointError(
                f"position {position} is outside {board}'s limits "
                f"[{config.min_position}, {config.max_position}] counts",
                "position",
            )
        if not (math.isfinite(torque_nm) and abs(torque_nm) <= MAX_TORQUE_NM):
            raise SetpointError(
                f"torque_nm {torque_nm} is outside ±{MAX_TORQUE_NM:g} Nm", "torque_nm"
            )
        if abs(pwm_offset) > MAX_PWM:
            raise SetpointError(
                f"pwm_offset {pwm_offset} is outside ±{MAX_PWM} (1e-4)", "pwm_offset"
            )
        now = self._clock()
        last = self._last.get(board)
        if mode == InputMode.POSITION and last is not None:
            dt = min(max(now - last.at_s, MIN_STEP_S), MAX_STEP_S)
            allowed = round(MAX_ROTOR_COUNTS_PER_S * dt)
            if abs(position - last.position) > allowed:
                raise SetpointError(
                    f"position step of {position - last.position} counts in {dt * 1e3:.0f} ms "
                    f"exceeds {allowed} (the actuator's {MAX_ROTOR_COUNTS_PER_S:.0f} counts/s)",
                    "position",
                )
        if mode == InputMode.POSITION:
            self._last[board] = _Last(position, now)
