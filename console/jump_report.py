"""What a squat jump that ends in hopping did after its landing, measured on the plant."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from backend.balance.metrics import touchdown_indices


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
    grf = np.asarray(grf_z_n, dtype=np.float64)
    tds = [int(i) for i in touchdown_indices(grf, rate_hz) if t[i] >= from_s]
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
