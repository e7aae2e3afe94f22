"""The body pose the 3D twin draws, measured by motion capture.

The boards cannot see the body (hip axis height and pitch), so without motion capture the
twin guesses it (console/twin_pose.py: upright, foot on the floor). With it, ``MocapBody``
listens for the motion-capture datagrams (sim/mocap.py's layout) on its own address, in its
own thread, and keeps the newest frame by capture time: frames arrive late and now and then
out of order, and a late one never replaces a newer pose. The hop panel listens on another
address (``ConsoleSettings.mocap``) only while it hops, so the two never share a socket.
"""

from __future__ import annotations

import select
import threading
from dataclasses import dataclass
from typing import Final

from console.hop_setup import open_mocap_socket
from console.twin_pose import BodyPose
from sim.mocap import MocapError, decode_mocap

#: How long the listening thread waits for a datagram before it looks at its stop flag.
_POLL_S: Final = 0.1
#: Datagrams read per wake-up at most (a burst after a stall is a few).
_BURST: Final = 64


@dataclass(frozen=True, slots=True)
class MeasuredBody:
    """One motion-capture frame of the body."""

    pose: BodyPose
    capture_time_us: int
    """When the cameras saw it, on the boards' clock."""


class MocapBody:
    """Listens for motion capture on ``address``; ``latest()`` is the newest frame."""

    def __init__(self, address: tuple[str, int]) -> None:
        self._sock = open_mocap_socket(address, "the twin")
        host, port = self._sock.getsockname()[:2]
        self.address: tuple[str, int] = (host, port)
        """Where it listens (the port chosen when ``address`` asked for port 0)."""
        self._latest: MeasuredBody | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="twin mocap", daemon=True)
        self.received = 0
        """Frames decoded."""
        self.malformed = 0
        """Datagrams refused (wrong size or magic, a non-finite pose)."""
        self.late = 0
        """Frames older than the newest already held (kept out)."""

    def start(self) -> None:
        """Start listening."""
        self._thread.start()

    def stop(self) -> None:
        """Stop listening and close the socket."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def latest(self) -> MeasuredBody | None:
        """The newest frame by capture time (None before the first)."""
        return self._latest

    def counters(self) -> dict[str, int]:
        """What arrived so far."""
        return {"received": self.received, "malformed": self.malformed, "late": self.late}

    def _run(self) -> None:
        sock = self._sock
        while not self._stop.is_set():
            ready, _, _ = select.select([sock], [], [], _POLL_S)
            if not ready:
                continue
            for _ in range(_BURST):
                try:
                    data = sock.recv(256)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    return  # closed under us: stopping
                self._take(data)

    def _take(self, data: bytes) -> None:
        try:
            _seq, sample = decode_mocap(data)
        except MocapError:
            self.malformed += 1
            return
        self.received += 1
        frame = MeasuredBody(
            BodyPose(sample.x_m, sample.z_m, sample.pitch_rad), round(sample.t_capture_s * 1e6)
        )
        newest = self._latest
        if newest is not None and frame.capture_time_us <= newest.capture_time_us:
            self.late += 1
            return
        self._latest = frame  # one reference swap: readers see the old frame or the new
