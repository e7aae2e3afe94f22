"""Recording to .rrd and reading back: every frame, exactly, and replay through the observer."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import console.recorder as recorder_module
from console.cli import main as jimi
from console.recorder import Recorder, RecordingError, read_recording
from console.recording import CHIRP_AMPLITUDE, identify_recording, record
from drivers.client import TelemetryFrame, connect
from drivers.messages import BoardConfig, Heartbeat, InputMode, Telemetry
from sim.emulator import Emulator
from sim.server import EmulatorServer
from tests.test_observer_bench import Host


def _frame(i: int) -> TelemetryFrame:
    telemetry = Telemetry(
        i, -i, 3, 4, 5, 6, 25.5 + i * 1e-3, 25_600, 1, 2, 3, -7, 8, 0x201, 9, 10, 11, 12,
        13, 14, -15, i, 2**32 - 1, 0,
    )  # fmt: skip
    return TelemetryFrame("Hip", i + 1, 4_000_000_000 + 500 * i, 4_000_000_123 + 500 * i, telemetry)


def test_frames_read_back_exactly(tmp_path: Path) -> None:
    frames = [_frame(i) for i in range(3000)]
    with Recorder(tmp_path / "run.rrd") as recorder:
        for frame in frames:
            recorder.add_frame(frame)
    assert recorder.flushes >= 2
    series = read_recording(tmp_path / "run.rrd")
    assert list(series) == [("Hip", "telemetry")]
    assert series[("Hip", "telemetry")].frames() == frames


def test_bad_paths_and_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"\.rrd"):
        Recorder(tmp_path / "run.txt")
    with pytest.raises(RecordingError, match="no recording"):
        read_recording(tmp_path / "missing.rrd")
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all" * 10)
    with pytest.raises(RecordingError, match="not a readable"):
        read_recording(junk)


def test_identify_from_a_recording(tmp_path: Path) -> None:
    emulator = Emulator()
    host = Host(emulator)
    host.arm(BoardConfig(input_mode=InputMode.SINE_BOUNCE, sine_amplitude=300_000))
    firmware = emulator.firmwares[0]
    path = tmp_path / "bench.rrd"
    with Recorder(path) as recorder:
        for k in range(round(8.0 / emulator.plant.dt)):
            if k % 100 == 0:
                host.send(Heartbeat(hold=True))
            emulator.step()
            t_us = k * 500
            recorder.add_frame(TelemetryFrame("Bench", k + 1, t_us, t_us, firmware.telemetry()))
    result = identify_recording(path)
    assert result["board"] == "Bench" and result["dt_s"] == pytest.approx(5e-4)
    assert set(result["parameters"]) >= {"r_m", "k_t", "l_m", "b_r"}
    for item in result["parameters"].values():
        low, high = item["ci95"]
        assert low <= item["value"] <= high
    # The panel's belief (R_m 2.64) is far from the bench (1.2): identification closes it.
    assert result["residual_after_w"] < 0.5 * result["residual_before_w"]
    assert jimi(["identify", str(path), "--json"]) == 0


async def test_record_command_excites_and_stops(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        summary = await record([(host, port)], 1.0, "chirp", tmp_path / "chirp.rrd")
        firmware = server.firmware("Bench")
        assert not firmware.armed  # an excited run ends with STOP
    board = summary["boards"]["Bench"]
    assert board["frames"] > 800 and board["lost_frames"] == 0
    assert board["armed_at_end"] and board["faults_at_end"] == []
    frames = read_recording(tmp_path / "chirp.rrd")[("Bench", "telemetry")].frames()
    positions = [f.telemetry.req_targ_pos for f in frames]
    # The chirp moved the setpoint through most of its +-CHIRP_AMPLITUDE.
    assert max(positions) - min(positions) > 1.5 * CHIRP_AMPLITUDE
    json.dumps(summary)


async def test_a_sine_recording_has_every_frame_and_can_be_identified(tmp_path: Path) -> None:
    # `--excite sine` sets BCast Per 1 as the chirp does: identification needs one frame per
    # firmware tick and refuses a recording of every other one.
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        summary = await record([(host, port)], 3.0, "sine", tmp_path / "sine.rrd")
        assert server.firmware("Bench").config.bcast_period == 1
    board = summary["boards"]["Bench"]
    assert board["frames"] > 4800 and board["lost_frames"] == 0  # 2 kHz: 6000 in 3 s
    result = identify_recording(tmp_path / "sine.rrd")
    assert result["parameters"]["k_t"]["value"] == pytest.approx(0.3, rel=0.05)


def test_the_writer_runs_below_the_receiving_loop(tmp_path: Path) -> None:
    # Every thread of the writer (rerun's own included) yields the CPU to this process.
    from console.rrd_writer import NICENESS

    with Recorder(tmp_path / "run.rrd", flush_s=0.0) as recorder:
        deadline = time.monotonic() + 10.0
        i = 0
        while recorder.flushes < 20 and time.monotonic() < deadline:
            recorder.add_frame(_frame(i))  # each row a block; reports are read as it goes
            i += 1
            time.sleep(0.01)  # once the writer reports blocks, its threads are up
        threads = Path(f"/proc/{recorder.writer_pid}/task")
        if not threads.is_dir():
            pytest.skip("no /proc to read the writer's threads from")
        # Field 19 of a task's stat is its nice value (after the ')' that ends the name).
        nice = [int(t.read_text().rsplit(")", 1)[1].split()[16]) for t in threads.glob("*/stat")]
    assert len(nice) > 1  # the writer's main thread and rerun's
    assert set(nice) == {min(19, os.nice(0) + NICENESS)}


def test_the_recorder_runs_no_thread_and_the_loop_feeds_the_pipe(tmp_path: Path) -> None:
    # No thread may share the interpreter lock with the receiving loop; a block larger than
    # the pipe holds is written to its end by the loop's writer callback, with no later call.
    names = tuple(f"v{k}" for k in range(64))
    rows = recorder_module.FLUSH_ROWS

    async def record() -> tuple[int, int, int]:
        threads = threading.active_count()
        recorder = Recorder(tmp_path / "big.rrd", flush_s=1e9)
        os.kill(recorder.writer_pid, signal.SIGSTOP)  # the pipe fills and stays full
        try:
            for blocks in range(20):  # 20 x 2000 rows x 67 x 8 bytes: about 21 MB
                for i in range(rows):
                    n = blocks * rows + i
                    recorder.add("Hip", "wide", names, n, n, n, [float(n)] * len(names))
            behind = recorder._pipe.behind
        finally:
            os.kill(recorder.writer_pid, signal.SIGCONT)
        for _ in range(3000):
            if recorder._pipe.behind == 0:
                break
            await asyncio.sleep(0.01)  # nothing but the loop runs the pipe now
        left = recorder._pipe.behind
        recorder.close()
        return threading.active_count() - threads, behind, left

    extra_threads, behind, left = asyncio.run(record())
    assert extra_threads == 0
    assert behind > 0 and left == 0
    series = read_recording(tmp_path / "big.rrd")[("Hip", "wide")]
    assert series.seq.tolist() == list(range(20 * rows))


def test_a_dead_writer_is_reported(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path / "run.rrd", flush_s=0.0)  # every row is a block
    recorder.add_frame(_frame(0))
    os.kill(recorder.writer_pid, signal.SIGKILL)
    with pytest.raises(RecordingError, match="writer"):
        for i in range(1, 10_000):
            recorder.add_frame(_frame(i))
            time.sleep(0.001)
    with pytest.raises(RecordingError, match="writer"):
        recorder.close()


def test_the_writer_refuses_a_broken_block(tmp_path: Path) -> None:
    from console.rrd_writer import HEADER_LEN, encode_block, run

    index = np.array([[1, 1, 1], [2, 2, 2]], np.int64)
    good = b"".join(bytes(p) for p in encode_block("Hip", "x", ("a", "b"), index, np.ones((2, 2))))
    out = io.StringIO()
    # A whole block, then one cut short: the first is written, the second reported.
    assert run(str(tmp_path / "cut.rrd"), io.BytesIO(good + good[:-5]), out) == 1
    reports = [json.loads(line) for line in out.getvalue().splitlines()]
    assert "wrote" in reports[0] and "ended after" in reports[1]["failed"]
    out = io.StringIO()
    huge = HEADER_LEN.pack(1 << 20) + b"{}"
    assert run(str(tmp_path / "huge.rrd"), io.BytesIO(huge), out) == 1
    assert "header of 1048576 bytes" in out.getvalue()
    out = io.StringIO()
    assert run(str(tmp_path / "ok.rrd"), io.BytesIO(good + HEADER_LEN.pack(0)), out) == 0
    assert read_recording(tmp_path / "ok.rrd")[("Hip", "x")].values.tolist() == [[1, 1]] * 2


def test_a_stuck_writer_is_reported_and_closed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(recorder_module, "QUEUE_BLOCKS", 2)
    monkeypatch.setattr(recorder_module, "STUCK_S", 0.5)
    monkeypatch.setattr(recorder_module, "FLUSH_ROWS", 4)
    recorder = Recorder(tmp_path / "run.rrd", flush_s=1e9)  # a block per 4 rows
    os.kill(recorder.writer_pid, signal.SIGSTOP)  # alive, reading nothing
    try:
        with pytest.raises(RecordingError, match="stuck"):
            for i in range(100_000):  # far more than the pipe and the queue hold
                recorder.add_frame(_frame(i))
        with pytest.raises(RecordingError, match="stuck"):
            recorder.add_frame(_frame(0))  # every later row is refused with the cause
        started = time.monotonic()
        with pytest.raises(RecordingError, match="stuck"):
            recorder.close()
        assert time.monotonic() - started < 30  # killed, not waited for forever
        with pytest.raises(RecordingError, match="closed"):
            recorder.add_frame(_frame(1))
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(recorder.writer_pid, signal.SIGKILL)


def _big_block(rows: int) -> bytes:
    from console.rrd_writer import encode_block

    index = np.repeat(np.arange(rows, dtype=np.int64)[:, None], 3, axis=1)
    values = np.ones((rows, 4))
    return b"".join(bytes(p) for p in encode_block("Hip", "x", tuple("abcd"), index, values))


def test_without_a_loop_a_pump_fills_the_pipe_and_with_one_it_writes_a_slice(
    tmp_path: Path,
) -> None:
    # 8000 rows x 7 x 8 bytes: about 450 kB, more than a loop's slice and less than the
    # enlarged pipe. A synchronous caller has no writer callback to finish it later.
    from console.rrd_pipe import PUMP_BYTES, WriterPipe

    block = _big_block(8000)
    pipe = WriterPipe(tmp_path / "sync.rrd")
    os.kill(pipe.process.pid, signal.SIGSTOP)  # nothing is read: only the pipe holds bytes
    try:
        import fcntl

        size = fcntl.fcntl(pipe._in, getattr(fcntl, "F_GETPIPE_SZ", 1032))
        if size < 2 * len(block):
            pytest.skip(f"the OS gave the pipe {size} bytes; the test needs {2 * len(block)}")
        pipe.send(block)
        pipe.pump()
        sync_behind = pipe.behind

        async def in_a_loop() -> int:
            pipe.send(block)
            pipe.pump()
            left = pipe.behind
            pipe._unwatch()
            return left

        loop_behind = asyncio.run(in_a_loop())
    finally:
        os.kill(pipe.process.pid, signal.SIGCONT)
    assert len(block) > PUMP_BYTES
    assert sync_behind == 0 and loop_behind == 1
    assert pipe.wait_for_room(0, 30.0)
    pipe.close_input()
    assert pipe.read_to_end(30.0)
    pipe.process.wait(30)
    pipe.close_output()
    assert read_recording(tmp_path / "sync.rrd")[("Hip", "x")].seq.size == 16_000


def test_the_pipe_waits_on_descriptors_above_1024(tmp_path: Path) -> None:
    import resource

    from console.rrd_pipe import WriterPipe

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if max(soft, hard if hard != resource.RLIM_INFINITY else 4096) < 1200:
        pytest.skip(f"only {soft}/{hard} descriptors allowed; the test needs 1200")
    if soft < 1200:
        resource.setrlimit(resource.RLIMIT_NOFILE, (1200, hard))
    held = []
    try:
        null = os.open(os.devnull, os.O_RDONLY)
        held.append(null)
        while held[-1] < 1030:
            held.append(os.dup(null))
        pipe = WriterPipe(tmp_path / "high.rrd")
        assert pipe._in > 1024 and pipe._out > 1024
        pipe.send(_big_block(10))
        assert pipe.wait_for_room(0, 30.0)
        pipe.close_input()
        assert pipe.read_to_end(30.0)
        pipe.process.wait(30)
        pipe.close_output()
    finally:
        for fd in held:
            os.close(fd)
        if soft < 1200:
            resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert read_recording(tmp_path / "high.rrd")[("Hip", "x")].seq.size == 10


async def test_a_recording_without_excitation_is_refused_with_the_way_to_record_one(
    tmp_path: Path,
) -> None:
    # An operator moves the board (sine bounce, at the board's default BCast Per 2) while
    # `jimi record --excite none` records it: identify refuses the frames every other tick
    # and says how to record what it accepts.
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        async with connect(host, port) as operator:
            config = await operator.request_config()
            assert config.bcast_period == 2
            bounce = replace(config, input_mode=InputMode.SINE_BOUNCE, sine_amplitude=200_000)
            await operator.write_config(bounce)
            await operator.move()
            await record([(host, port)], 2.0, "none", tmp_path / "every2.rrd")
            assert server.firmware("Bench").config.bcast_period == 2  # left as it was
            await operator.stop()
    with pytest.raises(RecordingError, match="frames skip firmware ticks") as refused:
        identify_recording(tmp_path / "every2.rrd")
    assert "`jimi record HOST:PORT --excite chirp -o FILE.rrd`" in str(refused.value)
    assert "`jimi record HOST:PORT --bcast-per 1 -o FILE.rrd`" in str(refused.value)
    # What the message says: --bcast-per 1 before the operator arms the board.
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        with pytest.raises(RecordingError, match="--bcast-per must be a whole number"):
            await record([(host, port)], 1.0, "none", tmp_path / "x.rrd", bcast_per=0)
        recording = asyncio.create_task(
            record([(host, port)], 4.0, "none", tmp_path / "every1.rrd", bcast_per=1)
        )
        while server.firmware("Bench").config.bcast_period != 1:
            assert not recording.done(), recording.result()
            await asyncio.sleep(0.01)
        async with connect(host, port) as operator:
            config = await operator.request_config()
            bounce = replace(config, input_mode=InputMode.SINE_BOUNCE, sine_amplitude=200_000)
            await operator.write_config(bounce)
            await operator.move()
            summary = await recording
            await operator.stop()
    assert summary["boards"]["Bench"]["lost_frames"] == 0
    result = identify_recording(tmp_path / "every1.rrd")
    assert result["parameters"]["k_t"]["value"] == pytest.approx(0.3, rel=0.05)
