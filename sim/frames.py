"""Helpers that turn board state into telemetry words: raw ADC channels and wire saturation."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Final

from drivers.messages import Telemetry
from drivers.protocol import TELEMETRY

#: Channel A reads the bus through a divider: 40 V full scale on the 12-bit ADC.
ADC_A_FULL_SCALE_V: Final = 40.0
#: Channel B reads a winding sensor of 0.5 V + 10 mV/degC against a 3.3 V reference.
ADC_B_REF_V: Final = 3.3
_ADC_MAX: Final = 4095
_A_PER_V: Final = _ADC_MAX / ADC_A_FULL_SCALE_V
_B_PER_V: Final = _ADC_MAX / ADC_B_REF_V


def adc_bus(v_bus_v: float) -> int:
    """Raw ADC count of channel A (bus voltage divider), clipped to 12 bits."""
    raw = round(v_bus_v * _A_PER_V)
    return raw if 0 <= raw <= _ADC_MAX else min(max(raw, 0), _ADC_MAX)


def adc_winding(temp_c: float) -> int:
    """Raw ADC count of channel B (winding temperature sensor), clipped to 12 bits."""
    raw = round((0.5 + 0.01 * temp_c) * _B_PER_V)
    return raw if 0 <= raw <= _ADC_MAX else min(max(raw, 0), _ADC_MAX)


_INT_RANGES: Final = {
    "i": (-(2**31), 2**31 - 1),
    "h": (-(2**15), 2**15 - 1),
    "H": (0, 2**16 - 1),
    "I": (0, 2**32 - 1),
}


def saturated(frame: Telemetry) -> Telemetry:
    """The frame with every integer field clamped to its wire type's range."""
    values = {}
    for f, code in zip(fields(Telemetry), TELEMETRY.format.lstrip("<"), strict=True):
        value = getattr(frame, f.name)
        if code in _INT_RANGES:
            low, high = _INT_RANGES[code]
            value = min(max(value, low), high)
        elif isinstance(value, float) and not math.isfinite(value):
            value = 0.0
        values[f.name] = value
    return Telemetry(**values)
