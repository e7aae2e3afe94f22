"""The hop controller's tick on two ``BoardClient``s: one place for ``jimi hop`` over UDP
(console/hop_udp.py) and the console's hop panel (console/hop_panel_run.py).

Both boards' frames arrive one by one in the event loop; the controller ticks once both
boards have spoken since the last tick (1 kHz when the host keeps up), on the latest frame of
each (latest wins) and the motion-capture frames read since. A frame already a few
milliseconds old when read (a busy host reads telemetry in bursts; the board clock is this
host's monotonic clock) is counted and does not trigger a tick. Each tick sends one POSITION
command per board.
"""

from __future__ import annotations

import socket
from typing import Final

from backend.balance.controller import ControlOutput, HopController
from backend.balance.state import MocapSample
from console.hop_setup import HopRunError, joint_sample
from drivers.client import BoardClient, TelemetryFrame, monotonic_us
from drivers.messages import InputMode
from sim.mocap import MocapError, decode_mocap

#: Telemetry older than this when read does not trigger a controller tick [us].
STALE_US: Final = 3_000
#: Motion-capture samples kept between ticks (200 Hz capture: far more than a tick's worth).
MAX_PENDING: Final = 64


class HopTick:
    """Latest frames of the Knee and Hip boards, the motion capture, and the tick."""

    def __init__(
        self, ctrl: HopController, knee: BoardClient, hip: BoardClient, control_every: int = 1
    ) -> None:
        self.ctrl = ctrl
        self.knee = knee
        self.hip = hip
        self.control_every = control_every
        """Tick on every n-th pair of fresh frames (1: every pair)."""
        self.latest: list[TelemetryFrame | None] = [None, None]
        """The newest frame of (Knee, Hip)."""
        self.pending: list[MocapSample] = []
        self._fresh = [0, 0]
        """Fresh frames of (Knee, Hip) since the last tick."""
        self.ticks = 0
        self.offered = 0
        """Frames offered (both boards), fresh or stale."""
        self.stale = 0
        """Frames skipped because they were already stale when read."""
        self.mocap_frames = 0
        self.malformed_mocap = 0

    def offer(self, frame: TelemetryFrame) -> bool:
        """Keep a board's frame; True when a tick is due (both boards fresh since the last)."""
        index = 0 if frame.board == self.knee.name else 1
        self.latest[index] = frame
        self.offered += 1
        if monotonic_us() - frame.board_time_us > STALE_US:
            self.stale += 1
            return False
        fresh = self._fresh
        fresh[index] += 1
        # Each board's own fresh frames: two of one board (the other lost or silent) must not
        # tick the controller on the other's old frame.
        if min(fresh) < self.control_every:
            return False
        fresh[0] = fresh[1] = 0
        return True

    def tick(self) -> tuple[ControlOutput, TelemetryFrame, TelemetryFrame]:
        """Run the controller on the latest frames and the motion capture read since the last
        tick, send both POSITION commands; returns (output, knee frame, hip frame)."""
        knee, hip = self.latest
        if knee is None or hip is None:
            raise HopRunError("a tick needs a frame of both boards first (offer says when)")
        # Taken before the update: a controller that raises does not fuse them twice.
        pending, self.pending = self.pending, []
        out = self.ctrl.update(
            joint_sample(hip.telemetry, hip.board_time_us),
            joint_sample(knee.telemetry, knee.board_time_us),
            pending,
        )
        self.ticks += 1
        hip_counts, knee_counts = out.rotor_counts_hip_knee
        self.knee.command(InputMode.POSITION, position=knee_counts)
        self.hip.command(InputMode.POSITION, position=hip_counts)
        return out, knee, hip

    def read_mocap(self, sock: socket.socket) -> None:
        """Read every waiting motion-capture datagram (a bad one is counted and skipped)."""
        while True:
            try:
                data = sock.recv(256)
            except BlockingIOError:
                return
            except OSError:
                self.malformed_mocap += 1
                return
            try:
                self.pending.append(decode_mocap(data)[1])
                self.mocap_frames += 1
                if len(self.pending) > MAX_PENDING:
                    del self.pending[:-MAX_PENDING]  # no tick for a while: keep the newest
            except MocapError:
                self.malformed_mocap += 1
