"""The per-hop log of a run: where the foot landed, the body's pitch, the speed and the joint
rates of every hop, from the same plant samples as the summary (``metrics.HopRecorder``).

A hop runs from one touchdown to the next. The foot's place is the foot centre relative to
the centre of mass (positive ahead), at touchdown and at lift-off; the speed is the centre of
mass's mean forward speed over the hop; the joint rates are the largest link speeds in it.
These are what Raibert's foot placement, the pitch rules and the HypoSEA's rate limit act on,
so a failing run shows in them hops before it falls.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np


def per_hop_log(
    t: np.ndarray,
    onsets: np.ndarray,
    offsets: np.ndarray,
    columns: dict[str, np.ndarray],
) -> list[dict[str, Any]]:
    """One entry per hop that has its next touchdown in the window.

    ``onsets`` and ``offsets`` index the touchdowns and lift-offs in ``t``; ``columns`` holds
    ``com_x``, ``foot_x``, ``pitch``, ``w_hip`` and ``w_knee`` over the same samples.
    """
    com_x, foot_x, pitch = columns["com_x"], columns["foot_x"], columns["pitch"]
    w_hip, w_knee = np.abs(columns["w_hip"]), np.abs(columns["w_knee"])
    hops: list[dict[str, Any]] = []
    for a, b in itertools.pairwise(onsets):
        lifts = offsets[(offsets > a) & (offsets < b)]
        if not len(lifts):
            continue  # no flight in between: not a hop
        lift = int(lifts[0])
        stride = float(t[b] - t[a])
        hops.append(
            {
                "t_s": round(float(t[a]), 4),
                "stance_s": round(float(t[lift] - t[a]), 4),
                "flight_s": round(float(t[b] - t[lift]), 4),
                "foot_ahead_touchdown_m": round(float(foot_x[a] - com_x[a]), 4),
                "foot_ahead_liftoff_m": round(float(foot_x[lift] - com_x[lift]), 4),
                "pitch_touchdown_rad": round(float(pitch[a]), 4),
                "pitch_liftoff_rad": round(float(pitch[lift]), 4),
                "speed_mps": round(float(com_x[b] - com_x[a]) / stride, 4),
                "peak_speed_rad_s": {
                    "hip": round(float(w_hip[a:b].max()), 3),
                    "knee": round(float(w_knee[a:b].max()), 3),
                },
            }
        )
    return hops
