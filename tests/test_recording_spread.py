"""A flush inside an event loop is spread over the loop's turns: one series' block per turn,
every row kept, the recording the same as one flushed all at once."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from console.recorder import Recorder, RecordingError, read_recording

NAMES = ("a", "b", "c")
SERIES = (("Hip", "telemetry"), ("Hip", "power"), ("Knee", "telemetry"), ("Knee", "power"))
FLUSH_S = 0.5


def _add(recorder: Recorder, key: tuple[str, str], n: int) -> None:
    at = SERIES.index(key)
    values = (float(n), n * 0.5 + at, -float(n * at))
    recorder.add(key[0], key[1], NAMES, 1_000_000 + 500 * n, n, 2_000_000 + 500 * n, values)


async def _record_spread(path: Path) -> tuple[int, list[int]]:
    """Rows in all four series, a flush falling due, then more rows between the turns.
    Returns the blocks sent by the call that found the flush due, and after each turn."""
    recorder = Recorder(path, flush_s=FLUSH_S)
    recorder.flush()  # nothing to send; the next flush is due FLUSH_S from now, not sooner
    n = 0
    for key in SERIES:
        _add(recorder, key, n)
    n += 1
    time.sleep(FLUSH_S * 1.5)  # the flush is due at the next row
    _add(recorder, SERIES[0], n)
    sent_in_add = recorder.blocks_sent
    after_turns = []
    for _ in range(6):
        await asyncio.sleep(0)  # one turn of the loop
        after_turns.append(recorder.blocks_sent)
        n += 1
        for key in SERIES:  # rows arriving while the spread is under way
            _add(recorder, key, n)
    recorder.close()
    return sent_in_add, after_turns


def _record_at_once(path: Path) -> None:
    """The same rows with no loop running: each flush sends every series at once."""
    with Recorder(path, flush_s=FLUSH_S) as recorder:
        for key in SERIES:
            _add(recorder, key, 0)
        time.sleep(FLUSH_S * 1.5)
        _add(recorder, SERIES[0], 1)
        for n in range(2, 8):
            for key in SERIES:
                _add(recorder, key, n)


def test_a_flush_in_a_loop_sends_a_block_per_turn_and_loses_nothing(tmp_path: Path) -> None:
    sent_in_add, after_turns = asyncio.run(_record_spread(tmp_path / "spread.rrd"))
    # The call that found the flush due sent nothing; each turn then sent one series' block.
    assert sent_in_add == 0
    assert after_turns[:5] == [1, 2, 3, 4, 4]
    spread = read_recording(tmp_path / "spread.rrd")
    _record_at_once(tmp_path / "once.rrd")
    once = read_recording(tmp_path / "once.rrd")
    assert sorted(spread) == sorted(once) == sorted(SERIES)
    for key in SERIES:
        got, want = spread[key], once[key]
        expected_seq = [0, 1, *range(2, 8)] if key == SERIES[0] else [0, *range(2, 8)]
        assert got.seq.tolist() == expected_seq
        assert got.names == want.names == NAMES
        for column in ("board_time_us", "seq", "host_time_us", "values"):
            np.testing.assert_array_equal(getattr(got, column), getattr(want, column))


def test_a_writer_dying_during_a_spread_is_raised_by_the_next_row(tmp_path: Path) -> None:
    async def record() -> list[dict[str, Any]]:
        loop = asyncio.get_running_loop()
        escaped: list[dict[str, Any]] = []
        loop.set_exception_handler(lambda _loop, context: escaped.append(context))
        recorder = Recorder(tmp_path / "dead.rrd", flush_s=FLUSH_S)
        recorder.flush()
        for key in SERIES:
            _add(recorder, key, 0)
        time.sleep(FLUSH_S * 1.5)
        _add(recorder, SERIES[0], 1)  # the spread starts
        await asyncio.sleep(0)  # one block sent
        os.kill(recorder.writer_pid, signal.SIGKILL)
        recorder._writer.wait(30)
        for _ in range(5):
            await asyncio.sleep(0)  # the rest of the spread meets a dead pipe, quietly
        time.sleep(FLUSH_S * 1.5)
        with pytest.raises(RecordingError, match="writer"):
            _add(recorder, SERIES[0], 2)  # the first row after the writer died
        with pytest.raises(RecordingError, match="writer"):
            recorder.close()
        return escaped

    assert asyncio.run(record()) == []  # nothing was raised into the loop


def test_a_spread_left_on_a_closed_loop_does_not_stop_flushing_by_time(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path / "two_loops.rrd", flush_s=FLUSH_S)

    async def first() -> None:
        recorder.flush()
        for key in SERIES:
            _add(recorder, key, 0)
        time.sleep(FLUSH_S * 1.5)
        _add(recorder, SERIES[0], 1)  # a spread starts; this loop stops before it ends

    async def second() -> list[int]:
        time.sleep(FLUSH_S * 1.5)
        for key in SERIES:
            _add(recorder, key, 2)  # due by time: a new spread on this loop
        sent = []
        for _ in range(6):
            await asyncio.sleep(0)
            sent.append(recorder.blocks_sent)
        return sent

    loop = asyncio.new_event_loop()
    try:
        loop.run_until_complete(first())
    finally:
        loop.close()
    left = recorder.blocks_sent
    assert left < len(SERIES)  # the first loop's spread was cut short
    sent = asyncio.run(second())
    # Every series has rows, so the second loop's spread sends all four, a block a turn.
    assert sent[-1] - left == len(SERIES)
    assert sent[0] < sent[-1]
    recorder.close()
    got = read_recording(tmp_path / "two_loops.rrd")
    assert got[SERIES[0]].seq.tolist() == [0, 1, 2]
    assert got[SERIES[3]].seq.tolist() == [0, 2]


def test_a_malformed_writer_report_is_the_failure_not_an_error_in_the_loop(
    tmp_path: Path,
) -> None:
    async def record() -> list[dict[str, Any]]:
        loop = asyncio.get_running_loop()
        escaped: list[dict[str, Any]] = []
        loop.set_exception_handler(lambda _loop, context: escaped.append(context))
        recorder = Recorder(tmp_path / "bad_report.rrd", flush_s=FLUSH_S)
        recorder.flush()
        # As if the writer had printed a report line whose figures are not two numbers.
        recorder._pipe._lines(b'{"wrote": 3}\n')
        for key in SERIES:
            _add(recorder, key, 0)
        time.sleep(FLUSH_S * 1.5)
        _add(recorder, SERIES[0], 1)  # the spread starts; its last turn reads the reports
        for _ in range(6):
            await asyncio.sleep(0)
        with pytest.raises(RecordingError, match="malformed report"):
            _add(recorder, SERIES[0], 2)
        with pytest.raises(RecordingError, match="malformed report"):
            recorder.close()
        return escaped

    assert asyncio.run(record()) == []
