"""What a hopping run achieved, from samples of the plant recorded at a fixed rate.

The recorder is fed the *truth* (the emulator's plant), because a report must measure the
robot, not the controller's belief about it. Every figure is computed over a window that
starts after the first ``settle_s`` seconds (the launch from standing is not a hop).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.balance.errors import BalanceError
from backend.balance.hop_log import per_hop_log
from backend.balance.rules import GRAVITY, peak_grf_n
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, JOINT_TORQUE_LIMIT_NM

#: HypoSEA-v2 spring stroke limit (seed 000); the joint limits are backend.hyposea's.
STROKE_LIMIT_M = 0.048
#: The foot counts as on the ground above this normal force [N].
CONTACT_N = 2.0
#: Gaps in contact shorter than this are a bounce at touchdown, not a flight [s].
MIN_FLIGHT_S = 0.04


def low_pass_50hz(x: np.ndarray, rate_hz: float, cutoff_hz: float = 50.0) -> np.ndarray:
    """Second-order Butterworth low-pass (bilinear transform), run forward once."""
    if not 2.0 * cutoff_hz < rate_hz:
        raise BalanceError(f"cut-off {cutoff_hz} Hz needs a rate above {2 * cutoff_hz} Hz")
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    q = math.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * norm
    b1, b2 = 2.0 * b0, b0
    a1 = 2.0 * (k * k - 1.0) * norm
    a2 = (1.0 - q * k + k * k) * norm
    y = np.empty_like(x)
    x1 = x2 = y1 = y2 = float(x[0]) if len(x) else 0.0
    for i, xi in enumerate(x.tolist()):
        yi = b0 * xi + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1, y2, y1 = x1, xi, y1, yi
        y[i] = yi
    return y


def _debounced(contact: np.ndarray, min_gap: int) -> np.ndarray:
    """Contact with every gap shorter than ``min_gap`` samples filled in."""
    out = contact.copy()
    off = np.flatnonzero(contact[:-1] & ~contact[1:]) + 1
    on = np.flatnonzero(~contact[:-1] & contact[1:]) + 1
    for a in off:
        later = on[on > a]
        if len(later) and later[0] - a < min_gap:
            out[a : later[0]] = True
    return out


def debounced_contact(grf_z_n: np.ndarray, rate_hz: float) -> np.ndarray:
    """Whether the foot is on the ground, sample by sample: the foot force above
    ``CONTACT_N``, with gaps shorter than ``MIN_FLIGHT_S`` (a bounce) filled in."""
    return _debounced(np.asarray(grf_z_n) > CONTACT_N, round(MIN_FLIGHT_S * rate_hz))


def touchdown_indices(grf_z_n: np.ndarray, rate_hz: float) -> np.ndarray:
    """Samples where the foot comes down after a flight (``debounced_contact``'s onsets)."""
    contact = debounced_contact(grf_z_n, rate_hz)
    return np.flatnonzero(~contact[:-1] & contact[1:]) + 1


@dataclass(slots=True)
class HopRecorder:
    """Columns of plant samples, appended once per recorder tick (mutable by design)."""

    rate_hz: float
    mass_kg: float
    settle_s: float = 2.0
    columns: dict[str, list[float]] = field(default_factory=dict)

    _NAMES = (
        "t",
        "grf_z",
        "body_x",
        "com_z",
        "tau_hip",
        "tau_knee",
        "w_hip",
        "w_knee",
        "q_e_hip",
        "q_e_knee",
        "p_elec",
        "p_rotor",
        "e_spring",
        "com_x",
        "foot_x",
        "pitch",
    )

    def __post_init__(self) -> None:
        self.columns = {name: [] for name in self._NAMES}

    def add(self, **values: float) -> None:
        """Append one sample; every column must be given."""
        for name in self._NAMES:
            self.columns[name].append(values[name])

    def array(self, name: str) -> np.ndarray:
        """One column as an array."""
        return np.asarray(self.columns[name], dtype=np.float64)

    def limit_peaks(self, keep: np.ndarray, spring_r_m: float) -> dict[str, Any]:
        """Per joint, the peak spring torque, link speed and spring stroke
        2 r (1 - cos q_e) over the samples ``keep`` selects, and the margins of the largest
        to the HypoSEA-v2's 65 Nm, 10.6 rad/s and 48 mm (negative: beyond the limit)."""
        if not keep.any():
            raise BalanceError("no samples selected for the joints' peaks")
        joints = ("hip", "knee")
        peak_tau = {j: float(np.abs(self.array(f"tau_{j}")[keep]).max()) for j in joints}
        peak_w = {j: float(np.abs(self.array(f"w_{j}")[keep]).max()) for j in joints}
        stroke = {
            j: float((2.0 * spring_r_m * (1.0 - np.cos(self.array(f"q_e_{j}")[keep]))).max())
            for j in joints
        }
        return {
            "peak_torque_nm": peak_tau,
            "peak_speed_rad_s": peak_w,
            "peak_spring_stroke_m": stroke,
            "margins": {
                "torque_nm": JOINT_TORQUE_LIMIT_NM - max(peak_tau.values()),
                "speed_rad_s": JOINT_SPEED_LIMIT_RAD_S - max(peak_w.values()),
                "spring_stroke_m": STROKE_LIMIT_M - max(stroke.values()),
            },
        }

    def summary(self, *, fell: bool, spring_r_m: float) -> dict[str, Any]:
        """The report of ``jimi hop`` (see docs/balance-controller.md for each key)."""
        t = self.array("t")
        if len(t) < 10:
            raise BalanceError("too few samples for a report")
        grf = self.array("grf_z")
        keep = t >= t[0] + self.settle_s
        if keep.sum() < 10:
            keep = np.ones_like(t, dtype=bool)
        tw = t[keep]
        duration = float(tw[-1] - tw[0])
        contact = debounced_contact(grf[keep], self.rate_hz)
        onsets = np.flatnonzero(~contact[:-1] & contact[1:]) + 1
        offsets = np.flatnonzero(contact[:-1] & ~contact[1:]) + 1
        hops = len(onsets)
        hop_hz = (hops - 1) / float(tw[onsets[-1]] - tw[onsets[0]]) if hops >= 2 else 0.0
        stance_fraction = float(contact.mean())
        weight = self.mass_kg * GRAVITY
        smooth = low_pass_50hz(grf, self.rate_hz)[keep]
        peaks: list[float] = []
        stance_times: list[float] = []
        spring_peaks: list[float] = []
        spring = self.array("e_spring")[keep]
        for a in onsets:
            ends = offsets[offsets > a]
            if not len(ends):
                break
            b = int(ends[0])
            peaks.append(float(smooth[a : b + 1].max()))
            spring_peaks.append(float(spring[a : b + 1].max()))
            stance_times.append(float(tw[b] - tw[a]))
        peak_bw = float(np.mean(peaks)) / weight if peaks else 0.0
        mean_ts = float(np.mean(stance_times)) if stance_times else 0.0
        stride = 1.0 / hop_hz if hop_hz > 0 else 0.0
        formula_bw = (
            peak_grf_n(self.mass_kg, mean_ts, max(stride - mean_ts, 0.0)) / weight
            if mean_ts > 0 and stride > mean_ts
            else 0.0
        )
        com_z = self.array("com_z")[keep]
        apex: list[float] = []
        for lift, next_lift in itertools.pairwise(offsets):
            nxt = onsets[(onsets > lift) & (onsets < next_lift)]
            if len(nxt):
                apex.append(float(com_z[lift : int(nxt[0]) + 1].max() - com_z[lift]))
        x = self.array("body_x")[keep]
        distance = float(x[-1] - x[0])
        dt = 1.0 / self.rate_hz
        e_elec = float(self.array("p_elec")[keep].sum() * dt)
        rotor_pos = float(np.clip(self.array("p_rotor")[keep], 0.0, None).sum() * dt)
        limits = self.limit_peaks(keep, spring_r_m)
        drift = float(np.abs(self.array("body_x") - self.array("body_x")[0]).max())
        log_columns = {
            name: self.array(name)[keep] for name in ("com_x", "foot_x", "pitch", "w_hip", "w_knee")
        }
        return {
            "fell": fell,
            "hop_hz": hop_hz,
            "stance_fraction": stance_fraction,
            "peak_grf_bw": peak_bw,
            "formula_peak_grf_bw": formula_bw,
            "peak_grf_error": peak_bw / formula_bw - 1.0 if formula_bw else None,
            "mean_speed_mps": distance / duration if duration > 0 else 0.0,
            "apex_height_m": {
                "mean": float(np.mean(apex)) if apex else 0.0,
                "std": float(np.std(apex)) if apex else 0.0,
            },
            **limits,
            "rotor_energy_j_per_hop": rotor_pos / hops if hops else 0.0,
            "spring_energy_j_per_hop": float(np.mean(spring_peaks)) if spring_peaks else 0.0,
            "electrical_energy_j_per_m": e_elec / abs(distance) if abs(distance) > 0.5 else None,
            "electrical_energy_j_per_hop": e_elec / hops if hops else 0.0,
            "hops": hops,
            "window_s": duration,
            "max_drift_m": drift,
            "per_hop": per_hop_log(tw, onsets, offsets, log_columns),
        }
