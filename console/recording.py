"""``jimi record`` and ``jimi identify``: record boards to .rrd, identify from a recording."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from backend.observer import ObserverParams, power_terms, smooth_run
from backend.observer.identify import LEADS, identify_run
from backend.observer.smoother import min_samples
from console.recorder import Recorder, RecordingError, read_recording
from drivers.client import (
    BoardClient,
    BoardNetwork,
    ClientOptions,
    TelemetryFrame,
    stop_boards,
)
from drivers.discovery import discover
from drivers.messages import LIMIT_BY_NAME, InputMode, Telemetry

EXCITATIONS = ("none", "sine", "chirp")
#: The BCast Per range a board takes [half-ms].
BCAST_PER = LIMIT_BY_NAME["bcast_period"]
#: Sine excitation: amplitude on the rotor [counts].
EXCITE_AMPLITUDE = 200_000
#: Chirp excitation for identification: rotor amplitude [counts] and the frequency [Hz] at
#: its start and at its end. The pendulum's spring resonance (about 1 Hz) is barely damped
#: and hardens with the swing, so a chirp through it swings the link far: 0.6 rad of rotor
#: gives about 0.4 rad of swing. It sweeps down: sweeping up, the hardening resonance rises
#: with the swing and the chirp drags it along (on one bench of the +-25 % draws the swing
#: grew to 1.3 rad of deflection and 15 A, the Overcurrent trip, by the end of 20 s);
#: sweeping down, the swing drops off the resonance's far side (2.2 A on that bench).
CHIRP_AMPLITUDE = 60_000
CHIRP_HZ = (3.0, 0.3)
#: A sine on the rotor added to the chirp: rotor amplitude [counts], frequency [Hz] and the
#: time both are faded in and out over [s]. The chirp alone turns the rotor at about 5 rad/s
#: rms, where the friction b_r dq_r is under 1 mN m rms against the current sensor's 3 mN m
#: of noise per sample (b_r scattered by 2 % rms over draws). Well above the spring's
#: resonance the spring isolates the link, so the rotor can turn at 38 rad/s peak for little
#: current (the spring's torque at 0.07 rad of deflection, the rotor's inertia), and the
#: friction's share grows with the speed squared. 5 Hz keeps the back-EMF under the 25.6 V
#: supply: the sine's 38 rad/s and the chirp's 11 rad/s at 3 Hz peak together near 48 rad/s,
#: 18 V at the widest draw's K_T 0.375. The fade starts and ends the target, chirp and sine,
#: at the centre without a step of speed.
ROTOR_SINE_AMPLITUDE = 120_000
ROTOR_SINE_HZ = 5.0
ROTOR_SINE_FADE_S = 1.0
#: Position commands per second during the chirp: fine steps, so the PID's reaction to each
#: step stays small (200 Hz steps drive current spikes of several amperes).
COMMAND_HZ = 1000.0
#: The board's first seconds armed that identification leaves out (arming, the first
#: commands).
ARMED_SKIP_S = 0.5


def chirp_target(centre: int, t: float, seconds: float) -> int:
    """The chirp's rotor target [counts] at ``t`` s into a chirp of ``seconds`` about ``centre``.

    A linear chirp (the phase is the integral of a frequency going from CHIRP_HZ[0] at the
    start to CHIRP_HZ[1] at ``seconds``) plus the rotor sine of ROTOR_SINE_HZ, both faded in
    and out over ROTOR_SINE_FADE_S with a raised cosine (the chirp starts at 3 Hz: unfaded,
    its speed would step by 11 rad/s at the start).
    """
    f0, f1 = CHIRP_HZ
    phase = 2 * math.pi * (f0 * t + (f1 - f0) * t * t / (2 * seconds))
    edge = min(1.0, max(0.0, min(t, seconds - t) / ROTOR_SINE_FADE_S))
    fade = 0.5 - 0.5 * math.cos(math.pi * edge)
    sine = math.sin(2 * math.pi * ROTOR_SINE_HZ * t)
    return centre + round(fade * (CHIRP_AMPLITUDE * math.sin(phase) + ROTOR_SINE_AMPLITUDE * sine))


#: Watchdog while exciting: a recording host is no real-time program (on a busy machine its
#: loop can stall for a few hundred ms), and a board that disarms mid-run leaves a recording
#: without excitation. The chirp moves the link gently, so a second of it unattended is safe.
EXCITE_WATCHDOG_MS = 1000


async def _excite_sine(client: BoardClient, bcast_per: int) -> None:
    config = await client.request_config()
    # Every frame, as the chirp: so the recording can be identified (jimi identify needs one
    # frame per firmware tick).
    await client.write_config(
        replace(
            config,
            input_mode=InputMode.SINE_BOUNCE,
            sine_amplitude=EXCITE_AMPLITUDE,
            bcast_period=bcast_per,
            watchdog_ms=max(config.watchdog_ms, EXCITE_WATCHDOG_MS),
        )
    )
    await client.move()


async def _excite_chirp(clients: Sequence[BoardClient], seconds: float, bcast_per: int) -> None:
    centres = {}
    for client in clients:
        config = await client.request_config()
        # Every frame (2 kHz on the bench): identification differentiates twice, and its
        # sample alignment of current and encoders is in whole frames.
        await client.write_config(
            replace(
                config,
                bcast_period=bcast_per,
                watchdog_ms=max(config.watchdog_ms, EXCITE_WATCHDOG_MS),
            )
        )
        await client.move()
        frame = client.latest or await client.next_frame()
        centres[client.name] = frame.telemetry.position
    loop = asyncio.get_running_loop()
    start = loop.time()
    tick = 0
    # Times come from the loop's clock, not from counting ticks: a late tick sends the
    # target of its true time, so the chirp's frequency stays what the run says it is.
    while (t := loop.time() - start) < seconds:
        for client in clients:
            target = chirp_target(centres[client.name], t, seconds)
            client.command(InputMode.POSITION, position=target)
        tick += 1
        await asyncio.sleep(max(0.0, start + tick / COMMAND_HZ - loop.time()))


async def _set_bcast_period(client: BoardClient, period: int) -> None:
    config = await client.request_config()
    if config.bcast_period != period:
        await client.write_config(replace(config, bcast_period=period))


async def record(
    endpoints: Sequence[tuple[str, int]],
    seconds: float,
    excite: str,
    out: Path,
    *,
    bcast_per: int | None = None,
) -> dict[str, Any]:
    """Record every telemetry frame of the boards for ``seconds``; excite them if asked.

    ``bcast_per`` sets the boards' BCast Per [half-ms] before recording (it stays set
    afterwards); None leaves it as the board has it with ``excite`` "none" (2 by default,
    which ``jimi identify`` refuses) and sets 1 with "sine" and "chirp". An excited run ends
    with STOP (the boards latch Emerg. Stop: clear it to run again).
    """
    if excite not in EXCITATIONS:
        raise RecordingError(f"--excite must be one of {EXCITATIONS}, got {excite!r}")
    if not 0 < seconds <= 3600:
        raise RecordingError(f"--seconds must be in (0, 3600], got {seconds}")
    if bcast_per is not None and (
        type(bcast_per) is not int or not BCAST_PER.low <= bcast_per <= BCAST_PER.high
    ):
        raise RecordingError(
            f"--bcast-per must be a whole number of half-ms in {BCAST_PER.low}..{BCAST_PER.high}"
            f", got {bcast_per}"
        )
    network = await BoardNetwork.open("127.0.0.1" if _loopback(endpoints) else "0.0.0.0")
    try:
        found = await discover(network, list(endpoints))
        missing = {f"{h}:{p}" for h, p in endpoints} - {f"{b.host}:{b.port}" for b in found}
        if missing:
            raise RecordingError(f"no answer from {sorted(missing)}")
        clients = [network.board(b.host, b.port, options=ClientOptions()) for b in found]
        with Recorder(out) as recorder:
            for client in clients:
                client.start()
                client.subscribe(recorder.add_frame)
            if bcast_per is not None and excite == "none":
                # (An excitation writes its own config, with this period in it.)
                for client in clients:
                    await _set_bcast_period(client, bcast_per)
            before = {c.name: c.counters() for c in clients}
            try:
                if excite == "sine":
                    for client in clients:
                        await _excite_sine(client, bcast_per or 1)
                    await asyncio.sleep(seconds)
                elif excite == "chirp":
                    await _excite_chirp(clients, seconds, bcast_per or 1)
                else:
                    await asyncio.sleep(seconds)
                # What the boards were doing at the end: an excitation cut short shows here.
                ended = {c.name: c.latest.telemetry if c.latest else None for c in clients}
            finally:
                if excite != "none":
                    failed = await stop_boards(clients)
                    if failed:
                        raise next(iter(failed.values()))
        boards = {}
        for client in clients:
            now, was = client.counters(), before[client.name]
            last = ended[client.name]
            boards[client.name] = {
                "frames": now.frames - was.frames,
                "lost_frames": now.lost - was.lost,
                "malformed": now.malformed - was.malformed,
                "armed_at_end": bool(last and last.armed),
                "faults_at_end": [f.name for f in last.fault_set if f.name] if last else [],
            }
        return {"path": str(out), "seconds": seconds, "excite": excite, "boards": boards}
    finally:
        await network.close()


def _loopback(endpoints: Sequence[tuple[str, int]]) -> bool:
    return all(host.startswith("127.") or host == "localhost" for host, _ in endpoints)


def _mean_abs_total(
    segments: Sequence[Sequence[Telemetry]], dt: float, params: ObserverParams, lead: int
) -> float:
    """Mean |Total error| [W] of the smoothed estimates of the segments under ``params``."""
    totals = [
        abs(power_terms(estimate, params).total)
        for segment in segments
        for estimate in smooth_run(segment, dt, params, electrical_lead=lead)
    ]
    return float(np.mean(totals)) if totals else math.nan


def _sample_time(frames: Sequence[TelemetryFrame]) -> float:
    """The board's sample time [s], from its encoder: position steps over quick_speed.

    Board stamps can be uneven (an emulator behind real time sends catch-up bursts); the
    encoder's own step over the firmware's last-sample speed is one sample time exactly.
    """
    pos = np.array([f.telemetry.position for f in frames], dtype=np.float64)
    quick = np.array([f.telemetry.quick_speed for f in frames[1:]], dtype=np.float64)
    moved = np.diff(pos)
    fast = np.abs(moved) >= 50  # well above the 1-count rounding of either figure
    if np.count_nonzero(fast) < 100:
        raise RecordingError("the rotor hardly moved: no sample time (and nothing to identify)")
    return float(np.median(moved[fast] / quick[fast]))


#: Share of moving frames whose encoder step may differ from quick_speed x the frame time
#: (beyond rounding, short of a lost frame) before a recording counts as sampled more
#: sparsely than every firmware tick. Every-tick frames show none; BCast Per 2 shows 70-90 %.
SPARSE_SHARE = 0.05


def _check_every_tick(frames: Sequence[TelemetryFrame], dt: float, board: str) -> None:
    """Refuse a recording whose frames are not one firmware tick apart (BCast Per > 1).

    Identification's held-voltage step (``backend.observer.identify``) pairs each frame with
    its neighbours as consecutive ticks of one held voltage; frames every other tick give a
    wrong L (+5 % at 1 ms on the bench) and a worse b_r. quick_speed is the speed over the
    firmware's last tick, so when frames come every tick the position step between frames is
    exactly quick_speed x dt; when they skip ticks it is the sum of several ticks' steps.
    """
    pos = np.array([f.telemetry.position for f in frames], dtype=np.float64)
    quick = np.array([f.telemetry.quick_speed for f in frames[1:]], dtype=np.float64)
    moved = np.diff(pos)
    off = np.abs(moved - quick * dt)
    fast = np.abs(moved) >= 50  # as in _sample_time: rounding is far below a count here
    lost = off > np.maximum(2.0, 0.05 * np.abs(moved))  # a lost frame, cut as a gap later
    uneven = fast & ~lost & (off > 0.5)
    share = np.count_nonzero(uneven) / max(1, np.count_nonzero(fast & ~lost))
    if share > SPARSE_SHARE:
        raise RecordingError(
            f"{board}: on {100 * share:.0f} % of moving frames the encoder's step between "
            f"frames is not quick_speed x {1e3 * dt:.3g} ms: the frames skip firmware ticks "
            "(recorded with BCast Per > 1, as `jimi record --excite none` leaves the boards' "
            "default 2). Identification needs a frame every firmware tick: record with "
            "`jimi record HOST:PORT --excite chirp -o FILE.rrd` (chirp and sine set BCast Per 1) "
            "or, for a board that another host moves, start "
            "`jimi record HOST:PORT --bcast-per 1 -o FILE.rrd` before that host arms it (a held "
            "board refuses config from others)"
        )


def identify_recording(
    path: Path, *, board: str | None = None, params: ObserverParams | None = None
) -> dict[str, Any]:
    """Identify the observer parameters of one board from a recording.

    ``params`` is the starting belief (default: the panel's): identification finds the
    parameters of ``backend.observer.identify`` whatever their start, but uses the belief's
    geometry (r, p, g1, g2, offsets) and m_l as given.

    Keys: ``board``, ``samples``, ``parameters: {NAME: {value, ci95}}`` (ObserverParams
    names; ``m_l*l_l`` for the link's mass moment), ``residual_before_w`` and
    ``residual_after_w`` (mean |Total error| of the power balance on the smoothed
    estimates, with the starting belief and with the identified one).
    """
    series = read_recording(path)
    boards = sorted(b for b, kind in series if kind == "telemetry")
    if not boards:
        raise RecordingError(f"{path} holds no telemetry")
    if board is None:
        if len(boards) > 1:
            raise RecordingError(f"{path} holds boards {boards}: name one with --board")
        board = boards[0]
    if board not in boards:
        raise RecordingError(f"{path} has no board {board!r}; it has {boards}")
    recorded = series[(board, "telemetry")]
    received = recorded.frames()
    if len(received) < 1000:
        raise RecordingError(f"{board}: {len(received)} frames are too few to identify from")
    dt = _sample_time(received)
    _check_every_tick(received, dt, board)
    # A missing frame breaks the uniform sampling the smoother needs: cut the run there, and
    # keep only the frames of an armed board (a fault or STOP ends the excitation). Neither
    # sequence numbers (they count ACKs too) nor board stamps (an emulator that fell behind
    # stamps a burst of catch-up steps close together) tell a skipped sample; the encoder
    # does: a frame follows its predecessor by one sample when the position moved by the
    # frame's own last-sample speed (quick_speed, counts/s) times the sample time.
    segments: list[list[Telemetry]] = [[]]
    last: Telemetry | None = None
    for frame in received:
        now = frame.telemetry
        if last is not None and now.armed:
            moved = now.position - last.position
            expected = now.quick_speed * dt
            gap = abs(moved - expected) > max(2.0, 0.05 * abs(moved))
        else:
            gap = False
        last = now
        if gap or not now.armed:
            if segments[-1]:
                segments.append([])
            if not now.armed:
                continue
        segments[-1].append(now)
    # The board's first ARMED_SKIP_S armed (arming, the first commands) is left out; a
    # segment shorter than the smoother's window and its edges carries nothing (and the
    # smoother refuses it). A lead of k samples pairs the channels over k fewer frames, so a
    # segment must hold the window at every lead identify_run tries.
    segments[0] = segments[0][round(ARMED_SKIP_S / dt) :]
    shortest = min_samples() + max(abs(lead) for lead in LEADS)
    usable = [s for s in segments if len(s) >= shortest]
    if sum(len(s) for s in usable) * dt < 2.0:
        raise RecordingError(f"{board}: less than 2 s of armed, unbroken frames to identify from")
    belief = params or ObserverParams()
    result = identify_run(usable, dt, belief, skip_s=0.0)
    return {
        "board": board,
        "samples": result.samples,
        "segments": len(usable),
        "dt_s": dt,
        "electrical_lead_samples": result.electrical_lead,
        "parameters": {
            p.name: {"value": p.value, "ci95": list(p.interval)} for p in result.parameters
        },
        "residual_before_w": _mean_abs_total(usable, dt, belief, result.electrical_lead),
        "residual_after_w": _mean_abs_total(usable, dt, result.params, result.electrical_lead),
    }
