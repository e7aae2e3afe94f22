"""Where the scope stream must show a gap: telemetry frames that the board sent but that
never arrived (lost on the link, or dropped because a browser fell behind).

A board numbers every datagram it sends to a host, telemetry and replies alike
(docs/protocol.md, "Sequence numbers"), so a jump of the telemetry's sequence number by
more than one is either lost datagrams or a reply in between. A reply takes no telemetry
slot, so a jump is a gap only when the board time moved on by more than
``GAP_PERIODS`` telemetry periods as well. Each gap travels as one NaN sample halfway
between the frames either side of it; the page never joins its trace across a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

#: A jump of the sequence number is a gap when the board time moved by more than this many
#: telemetry periods (a reply in between moves it by one).
GAP_PERIODS: Final = 1.5
_U32: Final = 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class LastSample:
    """The last item a scope stream sent: its sequence number and board time [s]."""

    seq: int
    time_s: float


def find_gaps(
    seqs: np.ndarray, times_s: np.ndarray, last: LastSample | None, period_s: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Gaps before items of a batch: (indices into the batch, marker times [s]).

    ``seqs`` and ``times_s`` are the batch's sequence numbers and board times, ``last`` the
    item sent before the batch (None: nothing before it), ``period_s`` the board's telemetry
    period (None when unknown: then every jump of the sequence number is a gap).
    """
    if len(seqs) != len(times_s):
        raise ValueError(f"{len(seqs)} sequence numbers for {len(times_s)} times")
    if len(seqs) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.float64)
    seq = seqs.astype(np.int64)
    prev_seq = np.concatenate(([last.seq if last else seq[0] - 1], seq[:-1]))
    prev_t = np.concatenate(([last.time_s if last else times_s[0]], times_s[:-1]))
    jump = (seq - prev_seq) & _U32
    gap = jump >= 2
    if period_s is not None:
        gap &= (times_s - prev_t) > GAP_PERIODS * period_s
    where = np.flatnonzero(gap)
    return where, (prev_t[where] + times_s[where]) / 2
