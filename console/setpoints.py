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

from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, JOINT_TORQUE_LIMIT_NM, HypoSeaParams
from console.errors import ConsoleError
from drivers.messages import COUNTS_PER_RAD, BoardConfig, InputMode

#: Max tested joint torque of the HypoSEA-v2 (seed 000) [Nm].
MAX_TORQUE_NM: Final = JOINT_TORQUE_LIMIT_NM
#: PWM duty range [1e-4].
MAX_PWM: Final = 10_000
#: Max joint velocity of the HypoSEA-v2 (seed 000), at the rotor [counts/s].
MAX_ROTOR_COUNTS_PER_S: Final = (
    JOINT_SPEED_LIMIT_RAD_S * HypoSeaParams().gear_ratio * COUNTS_PER_RAD
)
#: The position setpoint may run ahead of top speed by what top speed covers in this long:
#: a step (a new torque Mode, a jog) is fine, a stream faster than the actuator is not.
BURST_S: Final = 0.1
#: That allowance [counts]: a token bucket refilled at top speed, this deep.
BURST_COUNTS: Final = round(MAX_ROTOR_COUNTS_PER_S * BURST_S)


class SetpointError(ConsoleError):
    """A setpoint outside the limits (the message says which field and what is allowed)."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__("SETPOINT_LIMIT", message, field=field)


@dataclass(frozen=True, slots=True)
class _Last:
    position: int
    at_s: float
    budget: float
    """Counts the setpoint may still move right now (refills at top speed)."""


class SetpointGuard:
    """Checks each board's setpoints against its config and its previous setpoint."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._last: dict[str, _Last] = {}

    def armed(self, board: str, position: int) -> None:
        """The board was just armed at ``position``: steps are measured from there."""
        self._last[board] = _Last(position, self._clock(), BURST_COUNTS)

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
        if mode != InputMode.POSITION:
            return
        now = self._clock()
        last = self._last.get(board)
        budget = float(BURST_COUNTS)
        if last is not None:
            budget = min(budget, last.budget + MAX_ROTOR_COUNTS_PER_S * (now - last.at_s))
            step = abs(position - last.position)
            if step > budget:
                raise SetpointError(
                    f"position step of {position - last.position} counts exceeds the "
                    f"{budget:.0f} allowed now: setpoints may not outrun the actuator's "
                    f"{MAX_ROTOR_COUNTS_PER_S:.0f} counts/s by more than {BURST_COUNTS}",
                    "position",
                )
            budget -= step
        self._last[board] = _Last(position, now, budget)
