"""What ``identify_recording`` takes: frames every firmware tick, segments long enough.

Recordings are made headlessly from the bench emulator's own broadcasts (decoded datagrams,
board stamps from their headers), so the frames are what a board at that BCast Per sends.
About 10 s of CPU for the whole file.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from backend.observer.identify import LEADS
from backend.observer.smoother import min_samples
from console.recorder import Recorder, RecordingError
from console.recording import identify_recording
from drivers.client import TelemetryFrame
from drivers.messages import BoardConfig, Heartbeat, InputMode, Telemetry
from drivers.protocol import decode
from sim.emulator import Emulator, LocalHost
from sim.params import TrueParams


def broadcast_frames(bcast_period: int, seconds: float) -> list[TelemetryFrame]:
    """The frames a bench board broadcasts during ``seconds`` of sine bounce."""
    emulator = Emulator()
    host = LocalHost(emulator)
    config = BoardConfig(
        input_mode=InputMode.SINE_BOUNCE, sine_amplitude=300_000, bcast_period=bcast_period
    )
    host.arm(0, config)
    name = emulator.names[0]
    emulator.outbox(name)  # the replies to arming
    frames = []
    for k in range(round(seconds / emulator.plant.dt)):
        if k % 100 == 0:
            host.send(0, Heartbeat(hold=True))
        emulator.step()
        for data, _ in emulator.outbox(name):
            packet = decode(data, from_board=True)
            if isinstance(packet.message, Telemetry):
                stamp = packet.timestamp_us
                frames.append(TelemetryFrame(name, packet.seq, stamp, stamp, packet.message))
    return frames


def write(path: Path, frames: list[TelemetryFrame]) -> Path:
    """Record ``frames`` to ``path``."""
    with Recorder(path) as recorder:
        for frame in frames:
            recorder.add_frame(frame)
    return path


def test_a_recording_at_bcast_period_2_is_refused(tmp_path: Path) -> None:
    frames = broadcast_frames(2, 4.0)
    assert len(frames) == pytest.approx(4.0 / 1e-3, abs=2)  # 1 kHz, as BCast Per 2 says
    path = write(tmp_path / "sparse.rrd", frames)
    with pytest.raises(RecordingError, match=r"skip firmware ticks.*needs a frame every"):
        identify_recording(path)


@pytest.fixture(scope="module")
def every_tick() -> list[TelemetryFrame]:
    """6 s of every-tick broadcasts (BCast Per 1 on the 2 kHz bench)."""
    return broadcast_frames(1, 6.0)


def _fast_step(frames: list[TelemetryFrame], near: int) -> int:
    """The index, at or before ``near``, of a frame whose rotor moved over 20 counts: dropping
    it leaves a step the encoder shows as a lost frame."""
    k = near
    while abs(frames[k].telemetry.position - frames[k - 1].telemetry.position) < 20:
        k -= 1
    return k


@pytest.mark.parametrize("extra", [0, max(abs(lead) for lead in LEADS)])
def test_a_short_segment_after_a_lost_frame(
    tmp_path: Path, every_tick: list[TelemetryFrame], extra: int
) -> None:
    """A lost frame leaves a tail of min_samples() + extra frames. Every lead that
    identify_run tries shortens a segment by |lead|: a tail of min_samples() cannot be
    smoothed at lead +-1 and is left out (it once failed the whole recording); one that
    holds the window at every lead is kept."""
    tail = min_samples() + extra
    lost = _fast_step(every_tick, len(every_tick) - tail - 1)
    kept = every_tick[:lost] + every_tick[lost + 1 : lost + 1 + tail]
    result = identify_recording(write(tmp_path / "cut.rrd", kept))
    assert result["segments"] == (2 if extra else 1)
    # Frames every tick pass the BCast Per check, and the kept segments identify.
    assert result["dt_s"] == pytest.approx(5e-4)
    r_m = result["parameters"]["r_m"]["value"]
    assert r_m == pytest.approx(TrueParams().hyposea.r_ohm, rel=0.05)
