"""Recording board telemetry to rerun .rrd files, and reading recordings back as frames.

Every frame is kept, with the board's timestamp and sequence number as timelines. One
``rr.log`` costs tens of microseconds, far too much per channel at kHz rates, so frames are
buffered and sent as columns (``rr.send_columns``) in blocks of about 100 ms: one column of
rows holding every telemetry field, per board. The rerun viewer shows each field as a line
(the series names are stored with the data); ``read_recording`` turns the columns back into
the very ``Telemetry`` values that were received, for replay through the same flows.
"""

from __future__ import annotations

import asyncio
import subprocess
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from console.errors import ConsoleError
from console.rrd_pipe import PipeBroken, WriterPipe
from console.rrd_writer import HEADER_LEN, encode_block
from drivers.client import TelemetryFrame
from drivers.messages import Telemetry

TELEMETRY_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Telemetry))
_FLOAT_FIELDS = frozenset({"temp_c"})
FLUSH_S = 0.1
#: Rows buffered per series before a write regardless of time (bounds memory in replays).
FLUSH_ROWS = 2000


class RecordingError(ConsoleError):
    """A recording cannot be written or read (says what and why)."""

    def __init__(self, message: str) -> None:
        super().__init__("RECORDING", message)


#: Blocks (one per series per ~100 ms flush) the pipe may fall behind before the sending
#: (``flush``, or the last turn of a flush spread over the loop's turns) waits for it.
QUEUE_BLOCKS = 256
#: How long the sending waits for the writer to take anything before it calls it stuck [s].
STUCK_S = 10.0
#: How long ``close`` waits for the writer to write the rest and close the file [s].
CLOSE_S = 60.0
#: More series than this in one recording is refused (bounds memory and the file).
MAX_SERIES = 64

#: A series' block: (key, names, rows of (board_time_us, seq, host_time_us), rows of values).
Block = tuple[tuple[str, str], tuple[str, ...], NDArray[np.int64], NDArray[np.float64]]


class _Series:
    """The rows of one series buffered since the last flush, in preallocated arrays."""

    __slots__ = ("index", "names", "rows", "values")

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.rows = 0
        self.index: NDArray[np.int64] = np.empty((FLUSH_ROWS, 3), np.int64)
        self.values: NDArray[np.float64] = np.empty((FLUSH_ROWS, len(names)), np.float64)

    def take(self, key: tuple[str, str]) -> Block:
        """The rows buffered so far as a block; the buffers start again empty.

        The block's arrays are views of this series' buffers, not copies: the next rows
        ``add``-ed overwrite them. Encode the block (into the pipe's bytes) before adding more.
        """
        block = (key, self.names, self.index[: self.rows], self.values[: self.rows])
        self.rows = 0
        return block


class Recorder:
    """Buffers frames (and any named value series) and writes them in ~100 ms columns.

    The writing (Arrow columns, ``rr.send_columns``, rerun's encoder: several ms of CPU per
    block) happens in a process of its own (``console.rrd_writer``), fed raw arrays through a
    non-blocking pipe from the caller's own thread (``console.rrd_pipe``): no thread shares
    the interpreter lock with the loop that receives the datagrams. The loop spends an array
    row per frame and a copy into the pipe per block, one series' block per loop turn when
    an event loop runs in its thread (``flush`` sends them all at once). A writer that falls
    ``QUEUE_BLOCKS`` behind makes the sending wait (nothing is dropped); one that fails or
    dies has its error raised by the next ``add``, ``flush`` or ``close``.
    """

    def __init__(self, path: Path, *, flush_s: float = FLUSH_S) -> None:
        if path.suffix != ".rrd":
            raise RecordingError(f"a recording must be an .rrd file, got {path.name!r}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()  # an unwritable place fails here, not later in the writer
        except OSError as err:
            raise RecordingError(f"cannot write {path}: {err}") from err
        self.path = path
        self._flush_s = flush_s
        self._series: dict[tuple[str, str], _Series] = {}
        self._last_flush = time.monotonic()
        self._failure: str | None = None
        self._closed = False
        self.frames = 0
        """Telemetry frames recorded."""
        self.flushes = 0
        """Blocks written."""
        self.blocks_sent = 0
        """Blocks handed to the writer's pipe."""
        self._due: deque[tuple[str, str]] | None = None
        """Series whose blocks a spread flush has still to send (None: none under way)."""
        self._due_loop: asyncio.AbstractEventLoop | None = None
        """The loop whose turns that spread runs on."""
        self.flush_s_total = 0.0
        """Seconds the writer spent writing columns."""
        self.flush_times: deque[tuple[float, float]] = deque(maxlen=1000)
        """(perf_counter at start, seconds) of the latest writes, in the writer process (the
        clock is the system's monotonic one, shared by processes)."""
        self._pipe = WriterPipe(path)
        self._writer = self._pipe.process

    @property
    def writer_pid(self) -> int:
        """The writer process's id (for its CPU figures)."""
        return self._writer.pid

    def add_frame(self, frame: TelemetryFrame) -> None:
        """Record one telemetry frame (cheap: an array row; writes happen every ~100 ms)."""
        self.add(
            frame.board,
            "telemetry",
            TELEMETRY_FIELDS,
            frame.board_time_us,
            frame.seq,
            frame.host_time_us,
            _telemetry_values(frame.telemetry),
        )
        self.frames += 1

    def add(
        self,
        board: str,
        kind: str,
        names: tuple[str, ...],
        board_time_us: int,
        seq: int,
        host_time_us: int,
        values: Sequence[float],
    ) -> None:
        """Record a row of named values (e.g. an observer estimate) at a board time."""
        if self._closed:
            raise RecordingError(f"{self.path.name} is closed")
        if self._failure is not None:
            raise self._failed()  # every later row is refused with the first cause
        key = (board, kind)
        series = self._series.get(key)
        if series is None:
            if len(self._series) >= MAX_SERIES:
                raise RecordingError(
                    f"more than {MAX_SERIES} series: refusing an unbounded recording"
                )
            series = self._series[key] = _Series(names)
        elif series.names is not names and series.names != names:
            raise RecordingError(f"{board}/{kind}: the series names changed mid-run")
        row = series.rows
        if len(values) != len(series.names):
            raise RecordingError(
                f"{board}/{kind}: {len(series.names)} values expected per row, got {len(values)}"
            )
        try:
            series.values[row] = values
            series.index[row] = (board_time_us, seq, host_time_us)
        except (ValueError, TypeError, OverflowError) as err:
            raise RecordingError(f"{board}/{kind}: a row must hold numbers: {err}") from err
        series.rows = row + 1
        if row + 1 >= FLUSH_ROWS:
            self.flush()
        elif time.monotonic() - self._last_flush >= self._flush_s:
            self._flush_due()

    def _flush_due(self) -> None:
        """Time to hand the buffered rows over: at once without a loop in this thread, else
        one series' block per loop turn (``_send_next``).

        Taking, encoding and piping the blocks of every series in one go cost 0.4-1 ms of
        the loop's CPU in a single turn (two boards, telemetry and power terms); one block
        per turn keeps each turn's share to a block's worth. The rows a series gets while it
        waits for its turn go into its block: every row is kept, in order.
        """
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            self.flush()
            return
        self._check()
        self._last_flush = time.monotonic()
        if self._due is not None and self._due_loop is loop and not loop.is_closed():
            return  # the previous spread is still going: its blocks take these rows too
        # None under way, or one left on a loop that stopped for good (closed, or another
        # loop runs now): its callbacks will not run, so a new spread starts here.
        self._due = deque(key for key, series in self._series.items() if series.rows)
        self._due_loop = loop
        loop.call_soon(self._send_next, loop)

    def _send_next(self, loop: asyncio.AbstractEventLoop) -> None:
        """A loop callback: the next due series' block into the pipe, then (a turn later,
        once all are sent) the writer's reports. A failure is kept for the next ``add`` or
        ``close`` to raise, never raised into the loop."""
        if loop is not self._due_loop:
            return  # a spread left on an earlier loop: the one under way is not its own
        due = self._due
        if due is None or self._closed or self._failure is not None:
            self._due = None
            return
        try:
            if due:
                self._send_block(due.popleft())
                self._pipe.pump()
                loop.call_soon(self._send_next, loop)
                return
            self._due = None
            self._after_sending()
        except PipeBroken as err:
            self._failure = self._failure or f"the writer's pipe broke: {err}"
            self._due = None

    def _send_block(self, key: tuple[str, str]) -> None:
        """One series' buffered rows (if any) as a block into the pipe (PipeBroken)."""
        series = self._series[key]
        if series.rows:
            (board, kind), names, index, values = series.take(key)
            self._pipe.send(b"".join(encode_block(board, kind, names, index, values)))
            self.blocks_sent += 1

    def _after_sending(self) -> None:
        """Read the writer's reports; wait for it if it is far behind (PipeBroken)."""
        pipe = self._pipe
        pipe.read_reports()
        self._take_reports()
        if pipe.behind > QUEUE_BLOCKS and not pipe.wait_for_room(QUEUE_BLOCKS, STUCK_S):
            self._failure = f"the writer is stuck ({pipe.behind} blocks behind)"

    def flush(self) -> None:
        """Hand everything buffered to the writer now (waits only if it is far behind)."""
        self._check()
        if self._closed:
            raise RecordingError(f"{self.path.name} is closed")
        self._last_flush = time.monotonic()
        self._due = None  # everything goes now: a spread under way has nothing left to do
        try:
            for key in self._series:
                self._send_block(key)
            self._pipe.pump()
            self._after_sending()
        except PipeBroken as err:
            self._failure = self._failure or f"the writer's pipe broke: {err}"
        self._check()

    def _check(self) -> None:
        if self._failure is None and self._writer.poll() is not None and not self._closed:
            self._failure = f"the writer process ended (exit code {self._writer.returncode})"
        if self._failure is not None:
            raise self._failed()

    def _failed(self) -> RecordingError:
        said = "; ".join(self._pipe.diagnostics)
        detail = f" ({said})" if said else ""
        return RecordingError(f"writing {self.path.name} failed: {self._failure}{detail}")

    def _take_reports(self) -> None:
        """Count what the writer reported: blocks written and their time, or its failure."""
        reports = self._pipe.reports
        while reports:
            report = reports.popleft()
            if "wrote" in report:
                try:
                    started, spent = (float(v) for v in report["wrote"])
                except (TypeError, ValueError):
                    # Kept as the failure (raised by the next call), never into a loop.
                    self._failure = (
                        self._failure or f"the writer sent a malformed report {report!r}"
                    )
                    continue
                self.flushes += 1
                self.flush_s_total += spent
                self.flush_times.append((started, spent))
            elif "failed" in report:
                self._failure = self._failure or str(report["failed"])

    def close(self) -> None:
        """Write the rest, wait for the writer, and close the file."""
        if self._closed:
            return
        pipe = self._pipe
        try:
            self.flush()
        finally:
            self._closed = True
            if self._failure is None:
                try:
                    pipe.send(HEADER_LEN.pack(0))  # the end marker
                    if not pipe.wait_for_room(0, STUCK_S):
                        self._failure = f"the writer was stuck for {STUCK_S} s"
                except PipeBroken as err:
                    self._failure = f"the writer's pipe broke: {err}"
            if self._failure is not None and self._writer.poll() is None:
                # It cannot finish the file now (or reads nothing): do not wait for it.
                self._writer.kill()
            pipe.close_input()
            if not pipe.read_to_end(CLOSE_S):
                self._writer.kill()
                self._failure = self._failure or f"the writer did not finish in {CLOSE_S} s"
            try:
                code = self._writer.wait(CLOSE_S)
            except subprocess.TimeoutExpired:
                self._writer.kill()
                self._writer.wait()
                self._failure = self._failure or f"the writer did not finish in {CLOSE_S} s"
            else:
                if code != 0 and self._failure is None:
                    self._failure = f"the writer process ended with exit code {code}"
            pipe.close_output()
            self._take_reports()
        if self._failure is not None:
            raise self._failed()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Every field of a frame in one C call (a getattr loop costs several microseconds).
_telemetry_values = attrgetter(*TELEMETRY_FIELDS)


@dataclass(frozen=True, slots=True)
class RecordedSeries:
    """One entity of a recording: rows of named values with their timelines."""

    board: str
    kind: str
    names: tuple[str, ...]
    board_time_us: NDArray[np.int64]
    seq: NDArray[np.int64]
    host_time_us: NDArray[np.int64]
    values: NDArray[np.float64]
    """Shape (rows, len(names)), rows in sequence order."""

    def frames(self) -> list[TelemetryFrame]:
        """The telemetry frames, as they were received (``kind == "telemetry"`` only)."""
        if self.kind != "telemetry" or self.names != TELEMETRY_FIELDS:
            raise RecordingError(f"{self.board}/{self.kind} holds no telemetry of this version")
        out = []
        for k in range(len(self.seq)):
            row = self.values[k]
            args = [
                float(v) if name in _FLOAT_FIELDS else int(v)
                for name, v in zip(TELEMETRY_FIELDS, row, strict=True)
            ]
            out.append(
                TelemetryFrame(
                    self.board,
                    int(self.seq[k]),
                    int(self.board_time_us[k]),
                    int(self.host_time_us[k]),
                    Telemetry(*args),
                )
            )
        return out


def read_recording(path: Path) -> dict[tuple[str, str], RecordedSeries]:
    """Every board series of an .rrd file written by ``Recorder``, keyed (board, kind)."""
    from rerun.chunk import RrdReader  # the reader pulls in arrow; only needed here

    if not path.is_file():
        raise RecordingError(f"no recording at {path}")
    try:
        chunks = RrdReader(path).store().stream().to_chunks()
    except Exception as err:  # rerun raises its own types for a broken file
        raise RecordingError(f"{path} is not a readable .rrd recording: {err}") from err
    parts: dict[tuple[str, str], list[tuple[NDArray[np.int64], ...]]] = {}
    shapes: dict[tuple[str, str], list[NDArray[np.float64]]] = {}
    names: dict[tuple[str, str], tuple[str, ...]] = {}
    for chunk in chunks:
        entity = chunk.entity_path.strip("/").split("/")
        if len(entity) != 3 or entity[0] != "boards":
            continue
        key = (entity[1], entity[2])
        batch = chunk.to_record_batch()
        columns = batch.schema.names
        if "SeriesLines:names" in columns:
            names[key] = tuple(str(n) for n in batch.column("SeriesLines:names")[0].as_py())
        if "Scalars:scalars" not in columns or batch.num_rows == 0:
            continue
        width = len(batch.column("Scalars:scalars")[0])
        values = np.asarray(batch.column("Scalars:scalars").flatten(), dtype=np.float64)
        shapes.setdefault(key, []).append(values.reshape(batch.num_rows, width))
        parts.setdefault(key, []).append(
            tuple(
                np.asarray(batch.column(t).cast("int64"), dtype=np.int64)
                for t in ("board_time", "seq", "host_time")
            )
        )
    out = {}
    for key, blocks in parts.items():
        board_ns, seq, host_ns = (np.concatenate([b[i] for b in blocks]) for i in range(3))
        values = np.concatenate(shapes[key])
        order = np.argsort(seq, kind="stable")
        out[key] = RecordedSeries(
            key[0],
            key[1],
            names.get(key, ()),
            board_ns[order] // 1000,
            seq[order],
            host_ns[order] // 1000,
            values[order],
        )
    return out
