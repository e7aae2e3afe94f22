"""An emulated motion-capture system: the body's pose at about 200 Hz, late and irregularly.

Cameras sample the body (hip axis x, z and pitch) on a fixed 200 Hz grid; each frame is
stamped with its capture time on the boards' clock and delivered after a seeded random
latency: a few milliseconds of processing, an exponential jitter, and now and then a stall of
tens of milliseconds (the irregular latency seed 000 complains of), so frames can also arrive
out of order. A little seeded noise is added to every pose.

``MocapStream`` is the pure part (capture and delivery queues on an injected time);
``MocapSender`` sends its frames as UDP datagrams on loopback, pumped from the emulator's
real-time loop on the host's monotonic clock. Datagram layout (little-endian, 40 bytes)::

    magic "JMOC" | u32 seq | i64 t_capture_us | f64 x_m | f64 z_m | f64 pitch_rad

(``struct`` format ``<4sIqddd``; ``decode_mocap`` refuses anything else.)
"""

from __future__ import annotations

import heapq
import math
import random
import socket
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Protocol

from backend.balance.state import MocapSample
from sim.errors import SimError

_FORMAT: Final = struct.Struct("<4sIqddd")
_MAGIC: Final = b"JMOC"
#: Size of one motion-capture datagram.
MOCAP_DATAGRAM_BYTES: Final = _FORMAT.size


class MocapError(SimError):
    """A motion-capture datagram or setting is invalid; the message says what is allowed."""


class PoseLike(Protocol):
    """Anything with the body pose fields (``sim.jimi_sea_plant.BodyPose``)."""

    @property
    def x_m(self) -> float: ...
    @property
    def z_m(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...


@dataclass(frozen=True, slots=True)
class MocapSettings:
    """Rate, latency and noise of the emulated motion capture."""

    rate_hz: float = 200.0
    """Capture rate."""
    base_latency_s: float = 0.004
    """Fixed processing delay of every frame."""
    jitter_s: float = 0.004
    """Mean of the exponential extra delay."""
    stall_probability: float = 0.03
    """Chance that a frame is held up by a stall ..."""
    stall_s: tuple[float, float] = (0.015, 0.04)
    """... of a length uniform in this range."""
    position_noise_m: float = 0.0005
    """Standard deviation of the position noise."""
    pitch_noise_rad: float = 0.002
    """Standard deviation of the pitch noise."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise MocapError(f"rate_hz must lie in [1, 2000], got {self.rate_hz!r}")
        for name in ("base_latency_s", "jitter_s", "position_noise_m", "pitch_noise_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise MocapError(f"{name} must lie in [0, 1], got {value!r}")
        if not 0.0 <= self.stall_probability <= 1.0:
            raise MocapError(
                f"stall_probability must lie in [0, 1], got {self.stall_probability!r}"
            )
        lo, hi = self.stall_s
        if not (0.0 <= lo <= hi <= 1.0):
            raise MocapError(f"stall_s must be 0 <= low <= high <= 1 s, got {self.stall_s!r}")


def encode_mocap(seq: int, sample: MocapSample) -> bytes:
    """One frame as a datagram."""
    t_us = round(sample.t_capture_s * 1e6)
    return _FORMAT.pack(_MAGIC, seq & 0xFFFFFFFF, t_us, sample.x_m, sample.z_m, sample.pitch_rad)


def decode_mocap(data: bytes) -> tuple[int, MocapSample]:
    """(seq, frame) of a datagram; MocapError for a wrong size, magic or a non-finite value."""
    if len(data) != _FORMAT.size:
        raise MocapError(f"mocap datagram must be {_FORMAT.size} bytes, got {len(data)}")
    magic, seq, t_us, x, z, pitch = _FORMAT.unpack(data)
    if magic != _MAGIC:
        raise MocapError(f"mocap datagram must start with {_MAGIC!r}, got {magic!r}")
    if not all(math.isfinite(v) for v in (x, z, pitch)):
        raise MocapError("mocap datagram holds a non-finite pose")
    return seq, MocapSample(t_us * 1e-6, x, z, pitch)


#: Frame delays kept for reports: 10 minutes at 200 Hz.
LATENCY_HISTORY = 120_000


class MocapStream:
    """Capture on a grid, deliver late: ``poll(now)`` returns the datagrams due by ``now``."""

    def __init__(self, pose: Callable[[], PoseLike], settings: MocapSettings | None = None) -> None:
        self.settings = settings or MocapSettings()
        self._pose = pose
        self._rng = random.Random(self.settings.seed)
        self._period_ns = round(1e9 / self.settings.rate_hz)
        self._next_ns: int | None = None
        self._queue: list[tuple[int, int, bytes]] = []  # (delivery ns, seq, datagram)
        self._seq = 0
        # Bounded: an embedded console captures for its whole life (two streams at 200 Hz).
        self.latencies_s: deque[float] = deque(maxlen=LATENCY_HISTORY)
        """Delay of the latest frames captured (every frame of a run up to 10 min at 200 Hz)."""

    def _latency_s(self) -> float:
        s, rng = self.settings, self._rng
        delay = s.base_latency_s + (rng.expovariate(1.0 / s.jitter_s) if s.jitter_s else 0.0)
        if rng.random() < s.stall_probability:
            delay += rng.uniform(*s.stall_s)
        return delay

    def poll(self, now_ns: int) -> list[bytes]:
        """Capture every frame due by ``now_ns``, return those whose delivery time has come."""
        if self._next_ns is None:
            self._next_ns = now_ns
        s, rng = self.settings, self._rng
        while self._next_ns <= now_ns:
            pose = self._pose()
            self._seq += 1
            sample = MocapSample(
                self._next_ns * 1e-9,
                pose.x_m + rng.gauss(0.0, s.position_noise_m),
                pose.z_m + rng.gauss(0.0, s.position_noise_m),
                pose.pitch_rad + rng.gauss(0.0, s.pitch_noise_rad),
            )
            delay = self._latency_s()
            self.latencies_s.append(delay)
            due = self._next_ns + round(delay * 1e9)
            heapq.heappush(self._queue, (due, self._seq, encode_mocap(self._seq, sample)))
            self._next_ns += self._period_ns
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= now_ns:
            out.append(heapq.heappop(self._queue)[2])
        return out


class MocapSender:
    """A ``MocapStream`` whose frames leave as UDP datagrams to ``target`` on loopback.

    ``pump(now_ns)`` is called from the emulator's real-time loop after every physics step
    (the pose is then read between steps, never torn), on the host's monotonic clock, which
    is the boards' clock too: capture stamps and board timestamps compare directly.
    """

    def __init__(
        self,
        pose: Callable[[], PoseLike],
        target: tuple[str, int],
        settings: MocapSettings | None = None,
    ) -> None:
        if target[0] not in ("127.0.0.1", "localhost"):
            raise MocapError(
                f"the emulated motion capture sends on loopback only, not {target[0]!r}"
            )
        self.stream = MocapStream(pose, settings)
        self._target = target
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0
        """Datagrams sent."""
        self.errors = 0
        """Send errors (each frame lost alone)."""

    def pump(self, now_ns: int) -> None:
        """Capture what is due and send what has waited out its latency."""
        for data in self.stream.poll(now_ns):
            try:
                self._sock.sendto(data, self._target)
                self.sent += 1
            except OSError:
                self.errors += 1

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
