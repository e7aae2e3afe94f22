"""Motor builds of the HypoSEA: a winding (the plant's truth) and the firmware built for it.

A board's firmware is compiled for its motor: the current limiter and the TORQUE mode
current loop use the motor's K_T and R, the loop gains follow its L and R, and the Current
Limit it accepts stops at the motor's rating. Changing the plant's winding alone (a TOML
override) leaves a firmware that believes in another motor; a ``Motor`` changes both.

``panel`` is the emulator's default (K_T 0.3 Nm/A, as the seed's panel). ``table`` is the
same motor rewound for the HypoSEA-v2 table's 10.6 rad/s: fewer turns scale K_T by a, R and
L by a^2, so K_T^2 / R (the torque per square root of copper loss) and L / R stay, and a
torque heats the winding as much as before (docs/emulator.md, "The true constants and why").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Final

from backend.hyposea import HypoSeaParams
from drivers.messages import LIMIT_BY_NAME, BoardConfig
from sim.control import FirmwareConstants
from sim.errors import SimError

#: The current loop's bandwidth: P = L w and I = R w put its zero on the winding's L/R pole
#: (``FirmwareConstants.current_kp_v_per_a`` and ``current_ki_v_per_as``).
CURRENT_LOOP_RAD_S: Final = 1000.0
#: The wire's range of Current Limit, which every build's rating lies within.
_WIRE_LIMIT: Final = LIMIT_BY_NAME["current_limit_ma"]


@dataclass(frozen=True, slots=True)
class Motor:
    """One motor build: its winding's constants and what its board is set to."""

    name: str
    """Name of the build (``jimi hop --motor NAME``)."""
    k_t_nm_per_a: float
    """Torque and back-EMF constant of the winding, and of its firmware."""
    r_ohm: float
    """Winding resistance, and the firmware's."""
    l_h: float
    """Winding inductance (sets the current loop's P gain)."""
    hop_current_limit_ma: int
    """The board's Current Limit when hopping and jumping [mA]."""
    hop_pos_p_gain: int
    """The board's Pos P Gain when hopping [1e-6 PWM per count]: a rotor error e asks
    V e P / R of current, K_T V e P / R of torque, so a winding with another K_T / R needs
    another P for the same rotor stiffness."""
    current_limit_max_ma: int
    """The highest Current Limit the build's firmware accepts [mA]."""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise SimError(f"motor name must be a plain word, got {self.name!r}")
        for name in ("k_t_nm_per_a", "r_ohm", "l_h"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SimError(f"motor {name} must be a finite number > 0, got {value!r}")
        if not 1 <= self.hop_pos_p_gain <= 100_000_000:
            raise SimError(
                f"motor hop_pos_p_gain must lie in [1, 100000000], got {self.hop_pos_p_gain!r}"
            )
        default_ma = BoardConfig().current_limit_ma
        if not default_ma <= self.current_limit_max_ma <= _WIRE_LIMIT.high:
            # A board boots on the default config, and the wire cannot carry more.
            raise SimError(
                f"motor current_limit_max_ma must lie in [{default_ma} (the default config's "
                f"limit), {_WIRE_LIMIT.high} (the wire's)], got {self.current_limit_max_ma!r}"
            )
        if not _WIRE_LIMIT.low <= self.hop_current_limit_ma <= self.current_limit_max_ma:
            raise SimError(
                f"motor hop_current_limit_ma must lie in [{_WIRE_LIMIT.low}, current_limit_max_ma "
                f"{self.current_limit_max_ma}], got {self.hop_current_limit_ma!r}"
            )

    def truth(self, hyposea: HypoSeaParams) -> HypoSeaParams:
        """``hyposea`` with this motor's winding (everything else kept)."""
        return replace(hyposea, k_t_nm_per_a=self.k_t_nm_per_a, r_ohm=self.r_ohm, l_h=self.l_h)

    def firmware(self) -> FirmwareConstants:
        """The firmware built for this motor (the other constants as ``FirmwareConstants``)."""
        return FirmwareConstants(
            k_t_nm_per_a=self.k_t_nm_per_a,
            r_ohm=self.r_ohm,
            current_kp_v_per_a=self.l_h * CURRENT_LOOP_RAD_S,
            current_ki_v_per_as=self.r_ohm * CURRENT_LOOP_RAD_S,
            current_limit_max_ma=self.current_limit_max_ma,
        )

    def hop_torque_nm(self, gear_ratio: float = 17.0) -> float:
        """The joint torque the hop current limit gives, K_T N I [Nm]."""
        return self.k_t_nm_per_a * gear_ratio * self.hop_current_limit_ma * 1e-3


def rewound(base: Motor, name: str, k_t_nm_per_a: float, hop_current_limit_ma: int) -> Motor:
    """``base`` rewound to ``k_t_nm_per_a``: R and L scale with the square of K_T's ratio a,
    the current rating with 1 / a (the same copper, the same heat per torque; rounded down to
    whole amperes, never above the copper's), and the hop's P gain with a, so that K_T P / R,
    the rotor loop's torque per count, stays."""
    a = k_t_nm_per_a / base.k_t_nm_per_a
    return Motor(
        name=name,
        k_t_nm_per_a=k_t_nm_per_a,
        r_ohm=base.r_ohm * a * a,
        l_h=base.l_h * a * a,
        hop_current_limit_ma=hop_current_limit_ma,
        hop_pos_p_gain=round(base.hop_pos_p_gain * a),
        # Down to whole amperes; the 1e-9 keeps a ratio's rounding error from losing one.
        current_limit_max_ma=math.floor(base.current_limit_max_ma / a / 1000 + 1e-9) * 1000,
    )


#: The emulator's motor: HypoSeaParams' winding and FirmwareConstants' defaults, 12 A (61 Nm).
PANEL: Final = Motor(
    name="panel",
    k_t_nm_per_a=0.3,
    r_ohm=1.2,
    l_h=0.0014,
    hop_current_limit_ma=12_000,
    hop_pos_p_gain=1_000_000,
    current_limit_max_ma=20_000,
)
#: Meets both table figures: 25.6 V / (0.14 x 17) = 10.8 rad/s no-load at the joint, and
#: 27.3 A x 0.14 x 17 = 65 Nm. R 0.261 ohm, L 0.305 mH, P 466 667; the range tops at 42 A
#: (the panel's 20 A x 0.3 / 0.14 = 42.9 A, rounded down).
TABLE: Final = rewound(PANEL, "table", 0.14, 27_300)
MOTORS: Final = {m.name: m for m in (PANEL, TABLE)}


def motor(name: str) -> Motor:
    """The motor build called ``name``; SimError names the builds there are."""
    try:
        return MOTORS[name]
    except KeyError:
        raise SimError(f"unknown motor {name!r}; known: {sorted(MOTORS)}") from None
