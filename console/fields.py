"""What the page shows of a board: labels and units of config, telemetry, faults and modes.

The page builds its forms and tables from ``schema_json()`` (served at ``/api/schema``), so
the ranges come from ``drivers.messages.CONFIG_LIMITS`` and nothing is typed twice in JS.
Labels follow the seed's "Motor Board Viewer" panel.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Final

from drivers.messages import (
    CONFIG_LIMITS,
    COUNTS_PER_RAD,
    PWM_FULL_SCALE,
    Fault,
    InputMode,
    MotorState,
)

if TYPE_CHECKING:  # the frame's type only: this module stays free of the client
    from drivers.client import TelemetryFrame

#: The panel's labels of the config fields (units come from CONFIG_LIMITS).
CONFIG_LABELS: Final = MappingProxyType(
    {
        "enable_bcast": "Enable Bcast",
        "input_mode": "Input",
        "bcast_period": "BCast Per",
        "current_limit_ma": "Current Limit",
        "absolute_zero": "Absolute Zero",
        "min_position": "Min Position",
        "max_position": "Max Position",
        "pos_p_gain": "Pos P Gain",
        "pos_i_gain": "Pos I Gain",
        "pos_d_gain": "Pos D Gain",
        "pwm_offset": "PWM Offset",
        "desired_position": "Desired Pos.",
        "watchdog_ms": "Watchdog",
        "sine_amplitude": "Sine Amplitude",
        "sine_period_ms": "Sine Period",
        "overtemp_c": "Overtemp Trip",
        "overvoltage_mv": "Overvoltage Trip",
        "stall_ms": "Stall Time",
    }
)

#: Config fields shown in the panel's top block, in the seed's order (the rest sit in
#: "Configuration").
HEADER_FIELDS: Final = ("input_mode", "desired_position", "pwm_offset")


@dataclass(frozen=True, slots=True)
class TelemetryField:
    """One row of the live telemetry table."""

    name: str
    """Attribute of ``drivers.messages.Telemetry`` (or of the frame, for the time stamp)."""
    label: str
    """The panel's label."""
    unit: str
    """Unit shown in brackets; empty for raw values and bit sets."""


#: The telemetry table in the seed's order, then the protocol's extra fields.
TELEMETRY_FIELDS: Final = (
    TelemetryField("position", "Position", "counts"),
    TelemetryField("velocity", "Velocity", "counts/s"),
    TelemetryField("torque_mnm", "Torque", "mNm"),
    TelemetryField("pid_output", "PID Output", "1e-4 duty"),
    TelemetryField("pid_error", "PID Error", "counts"),
    TelemetryField("current_ma", "Current", "mA"),
    TelemetryField("temp_c", "Temp", "°C"),
    TelemetryField("v_supply_mv", "V_Supply", "mV"),
    TelemetryField("board_time_us", "Time stamp", "µs"),
    TelemetryField("faults", "Faults", "bits"),
    TelemetryField("analog_a", "Analog A", "12-bit"),
    TelemetryField("analog_b", "Analog B", "12-bit"),
    TelemetryField("deflection", "Deflection", "counts"),
    TelemetryField("quick_speed", "Quick Speed", "counts/s"),
    TelemetryField("motor_state", "Motor State", "bits"),
    TelemetryField("real_current_ma", "Real Current", "mA"),
    TelemetryField("relative_pos", "Relative Pos", "counts"),
    TelemetryField("target_pos", "Target Pos", "counts"),
    TelemetryField("temp_targ_pos", "Temp Targ Pos", "counts"),
    TelemetryField("req_targ_pos", "Req Targ Pos", "counts"),
    TelemetryField("twin_pos", "Twin Pos", "counts"),
    TelemetryField("pwm", "PWM", "1e-4 duty"),
    TelemetryField("last_cmd_seq", "Last Cmd Seq", ""),
    TelemetryField("rx_malformed", "Board Rx Malformed", ""),
    TelemetryField("rx_stale", "Board Rx Stale", ""),
)

_FAULT_LABELS: Final = MappingProxyType(
    {
        Fault.OVERCURRENT: "Overcurrent",
        Fault.OVERTEMP: "Overtemp",
        Fault.OVERVOLTAGE: "Overvoltage",
        Fault.MOTOR_STALL: "Motor Stall",
        Fault.EMERGENCY_STOP: "Emerg. Stop",
        Fault.WATCHDOG: "Watchdog",
        Fault.FLASH_CORRUPT: "Flash Corrupt",
    }
)

_MODE_LABELS: Final = MappingProxyType(
    {
        InputMode.IDLE: "Idle",
        InputMode.POSITION: "Position",
        InputMode.SINE_BOUNCE: "Sine Bounce",
        InputMode.TORQUE: "Torque",
        InputMode.PWM: "PWM",
    }
)

#: Name and version of the config files that Save Config writes and Load Config reads.
CONFIG_FILE_FORMAT: Final = "jimi-board-config"
CONFIG_FILE_VERSION: Final = 1


def fault_names(bits: int) -> list[str]:
    """Enum names of the faults set in ``bits`` (unknown bits are named by number)."""
    names = [f.name for f in Fault if f and bits & f and f.name]
    known = sum(int(f) for f in Fault)
    names += [f"BIT{k}" for k in range(16) if bits & (1 << k) & ~known]
    return names


def schema_json() -> dict[str, Any]:
    """Everything the page needs to build its forms and tables, and to validate input."""
    return {
        "counts_per_rad": COUNTS_PER_RAD,
        "config_fields": [
            {
                "name": lim.name,
                "label": CONFIG_LABELS[lim.name],
                "low": lim.low,
                "high": lim.high,
                "unit": lim.unit,
                "doc": lim.doc,
                # Position in the panel's top block (None: in "Configuration").
                "header": HEADER_FIELDS.index(lim.name) if lim.name in HEADER_FIELDS else None,
            }
            for lim in CONFIG_LIMITS
        ],
        "telemetry_fields": [
            {"name": f.name, "label": f.label, "unit": f.unit} for f in TELEMETRY_FIELDS
        ],
        "faults": [
            {"name": f.name, "bit": int(f), "label": label} for f, label in _FAULT_LABELS.items()
        ],
        "input_modes": [
            {"name": m.name, "value": int(m), "label": label} for m, label in _MODE_LABELS.items()
        ],
        "motor_state_bits": [{"name": s.name, "bit": int(s)} for s in MotorState if s.name],
        "config_file": {"format": CONFIG_FILE_FORMAT, "version": CONFIG_FILE_VERSION},
    }


def electrical_power_w(frame: TelemetryFrame) -> float:
    """Power into the motor's terminals, v_a * i with v_a = duty * V_supply (the seed's P_s),
    from one telemetry frame [W]."""
    t = frame.telemetry
    return (t.pwm / PWM_FULL_SCALE) * t.v_supply_v * t.current_a
