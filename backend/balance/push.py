"""A push mid-run: how the free robot notices one from its estimate, and what changes then.

A push on the body acts above the centre of mass, so it adds angular momentum as well as
speed; in flight nothing but the leg's swing can move that momentum, and only by trading
body pitch for leg rotation (docs/balance-controller.md, "Pushed mid-run on the table
motor"). The rule is gated on a detected push; an unpushed run never enters it:

- detection: in flight the centre of mass is ballistic, so its horizontal speed and the
  angular momentum about it are constant; the estimate (corrected by motion capture) moving
  away from its lift-off values is a push. At a lift-off, a speed far from the ramped command
  is a push the stance took (the stance's estimate has no model of external forces);
- while it acts: the flight's pitch task is weighted above the foot's placement, with the
  hip's rate held within a cap; the stance that follows takes the momentum rule at its full
  share from touchdown, and the stride is not learnt by the placement integral or by the
  hop-to-hop momentum bias (a push is not the gait's error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from backend.balance.errors import BalanceError


@dataclass(frozen=True, slots=True)
class PushRule:
    """Constants of the pushed-run rule (free robot running on a fast motor)."""

    flight_speed_jump_mps: float = 0.3
    """Flight: the estimated horizontal CoM speed this far from its lift-off value is a push
    (a push of 10 N s moves it by 1.2 m/s)."""
    flight_momentum_jump_nms: float = 0.12
    """Flight: the estimated angular momentum about the CoM this far from its lift-off value
    is a push (10 N s on the body, 4.4 cm above the CoM, adds 0.44 N m s)."""
    speed_error_mps: float = 0.5
    """Stance and lift-off: the estimated speed this far from the ramped command is a push
    (unpushed running strides stay within about 0.05 m/s of it)."""
    stance_fast_after: float = 0.15
    """Stance: a speed too high is judged from this fraction of T_S on (the rolling-foot
    estimate dips in the touchdown's first 20-30 ms)."""
    stance_slow_after: float = 0.5
    """Stance: a speed too low is judged from this fraction of T_S on (the estimate reads
    0.1-0.5 m/s in the first 30 % of an unpushed stance at 1.0 m/s)."""
    flight_weights: tuple[float, float, float] = (0.3, 0.3, 3.0)
    """Pushed flight: weights of foot x, foot z and pitch acceleration (the gait's are
    (1, 1, 0.1))."""
    hip_rate_cap_rad_s: float = 10.0
    """Pushed flight: the hip link's rate is held within this (HypoSEA-v2: 10.6 rad/s)."""
    hip_rate_horizon_s: float = 0.02
    """Pushed flight: the hip may reach its cap this far ahead, not sooner."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(x) and x > 0.0 for x in values):
                raise BalanceError(f"push rule {f.name} must be finite and > 0, got {value!r}")


def pushed_in_flight(
    rule: PushRule,
    liftoff: tuple[float, float],
    now: tuple[float, float],
) -> bool:
    """Whether (horizontal CoM speed, angular momentum about the CoM) ``now`` moved from their
    ``liftoff`` values beyond the rule's thresholds: in flight both are constant."""
    return (
        abs(now[0] - liftoff[0]) > rule.flight_speed_jump_mps
        or abs(now[1] - liftoff[1]) > rule.flight_momentum_jump_nms
    )


def pushed_in_stance(rule: PushRule, liftoff_speed_mps: float, speed_ref_mps: float) -> bool:
    """Whether a stance lifted off at a speed a push must have made (far from the command)."""
    return abs(liftoff_speed_mps - speed_ref_mps) > rule.speed_error_mps
