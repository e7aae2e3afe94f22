"""What a squat jump that ends in hopping did after its landing, measured on the plant."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from backend.balance.metrics import CONTACT_N, MIN_FLIGHT_S


def touchdown_indices(grf_z_n: npt.ArrayLike, rate_hz: float) -> npt.NDArray[np.intp]:
    """Samples where the foot comes down after a flight: the foot force rises above
    ``CONTACT_N`` after at least ``MIN_FLIGHT_S`` below it (shorter gaps are a bounce)."""
    contact = np.asarray(grf_z_n, dtype=np.float64) > CONTACT_N
    min_gap = round(MIN_FLIGHT_S * rate_hz)
    onsets = np.flatnonzero(~contact[:-1] & contact[1:]) + 1
    offsets = np.flatnonzero(contact[:-1] & ~contact[1:]) + 1
    keep = [
        int(a)
        for a in onsets
        if not len(offsets[offsets < a]) or a - offsets[offsets < a][-1] >= min_gap
    ]
    return np.asarray(keep, dtype=np.intp)


def after_landing(
    t_s: npt.ArrayLike,
    grf_z_n: npt.ArrayLike,
    pitch_rad: npt.ArrayLike,
    from_s: float,
    rate_hz: float,
) -> dict[str, Any] | None:
    """From the first touchdown at or after ``from_s`` (the hand-over) on: its time, the hops
    that followed (touchdowns after it), their rate, the time covered and the body's largest
    pitch; None if the foot never came down."""
    t = np.asarray(t_s, dtype=np.float64)
    tds = [i for i in touchdown_indices(grf_z_n, rate_hz) if t[i] >= from_s]
    if not tds:
        return None
    span = float(t[tds[-1]] - t[tds[0]])
    pitch = np.abs(np.asarray(pitch_rad, dtype=np.float64)[tds[0] :])
    return {
        "landing_s": float(t[tds[0]]),
        "hops": len(tds) - 1,
        "hop_hz": (len(tds) - 1) / span if span > 0.0 else 0.0,
        "seconds": float(t[-1] - t[tds[0]]),
        "max_pitch_rad": float(pitch.max()),
    }
