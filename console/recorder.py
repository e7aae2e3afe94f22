"""Recording board telemetry to rerun .rrd files, and reading recordings back as frames.

Every frame is kept, with the board's timestamp and sequence number as timelines. One
``rr.log`` costs tens of microseconds, far too much per channel at kHz rates, so frames are
buffered and sent as columns (``rr.send_columns``) in blocks of about 100 ms: one column of
rows holding every telemetry field, per board. The rerun viewer shows each field as a line
(the series names are stored with the data); ``read_recording`` turns the columns back into
the very ``Telemetry`` values that were received, for replay through the same flows.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter
from pathlib import Path

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from console.errors import ConsoleError
from drivers.client import TelemetryFrame
from drivers.messages import Telemetry

APPLICATION_ID = "jimi-console"
#: Layout version of what the recorder writes; a reader refuses others.
FORMAT = 1
TELEMETRY_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Telemetry))
_FLOAT_FIELDS = frozenset({"temp_c"})
FLUSH_S = 0.1
#: Rows buffered per series before a write regardless of time (bounds memory in replays).
FLUSH_ROWS = 2000


class RecordingError(ConsoleError):
    """A recording cannot be written or read (says what and why)."""

    def __init__(self, message: str) -> None:
        super().__init__("RECORDING", message)


def _entity(board: str, kind: str) -> str:
    return f"boards/{board}/{kind}"


Rows = list[tuple[int, int, int, Sequence[float]]]
#: Blocks (one per ~100 ms flush) the writer may fall behind before ``flush`` waits for it.
QUEUE_BLOCKS = 64
#: How long ``flush`` waits for room in the queue before it calls the writer stuck [s].
STUCK_S = 10.0


class Recorder:
    """Buffers frames (and any named value series) and writes them in ~100 ms columns.

    The writing (arrays, Arrow columns, ``rr.send_columns``: several ms of CPU per block)
    happens on a writer thread of its own, fed through a bounded queue: the caller's loop
    only hands over the block it buffered, so recording never stalls the loop that receives
    the datagrams. A writer that falls ``QUEUE_BLOCKS`` behind makes ``flush`` wait (nothing
    is dropped); one that fails has its error raised by the next ``flush`` or ``close``.
    """

    def __init__(self, path: Path, *, flush_s: float = FLUSH_S) -> None:
        if path.suffix != ".rrd":
            raise RecordingError(f"a recording must be an .rrd file, got {path.name!r}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RecordingError(f"cannot create {path.parent}: {err}") from err
        self.path = path
        self._flush_s = flush_s
        self._stream = rr.RecordingStream(APPLICATION_ID)
        self._stream.save(str(path))
        rr.log("recording", rr.TextDocument(f"jimi recording format {FORMAT}"), static=True,
               recording=self._stream)  # fmt: skip
        # (board, kind) -> rows of (board_time_us, seq, host_time_us, values)
        self._rows: dict[tuple[str, str], Rows] = {}
        self._names: dict[tuple[str, str], tuple[str, ...]] = {}
        self._named_keys: set[tuple[str, str]] = set()
        self._last_flush = time.monotonic()
        self._queue: queue.Queue[dict[tuple[str, str], Rows] | None] = queue.Queue(QUEUE_BLOCKS)
        self._failure: BaseException | None = None
        self._closed = False
        self.frames = 0
        """Telemetry frames recorded."""
        self.flushes = 0
        """Blocks written."""
        self.flush_s_total = 0.0
        """Seconds the writer thread spent writing columns."""
        self.flush_times: deque[tuple[float, float]] = deque(maxlen=1000)
        """(perf_counter at start, seconds) of the latest writes, on the writer thread."""
        self._writer = threading.Thread(target=self._write_loop, name="rrd-writer", daemon=True)
        self._writer.start()

    def add_frame(self, frame: TelemetryFrame) -> None:
        """Record one telemetry frame (cheap: a tuple append; writes happen every ~100 ms)."""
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
        key = (board, kind)
        known = self._names.setdefault(key, names)
        if known != names or len(values) != len(names):
            raise RecordingError(f"{board}/{kind}: the series names or count changed mid-run")
        if len(self._names) > 64:
            raise RecordingError("more than 64 series: refusing an unbounded recording")
        rows = self._rows.get(key)
        if rows is None:
            rows = self._rows[key] = []
        rows.append((board_time_us, seq, host_time_us, values))
        if len(rows) >= FLUSH_ROWS or time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def flush(self) -> None:
        """Hand what is buffered to the writer thread (waits only if it is far behind)."""
        if self._failure is not None:
            raise RecordingError(f"writing {self.path.name} failed: {self._failure}")
        if self._closed:
            raise RecordingError(f"{self.path.name} is closed")
        block = {key: rows for key, rows in self._rows.items() if rows}
        self._last_flush = time.monotonic()
        if not block:
            return
        self._rows = {key: [] for key in self._rows}
        try:
            self._queue.put(block, timeout=STUCK_S)
        except queue.Full:
            raise RecordingError(
                f"the writer of {self.path.name} is stuck ({QUEUE_BLOCKS} blocks behind)"
            ) from None

    def _write_loop(self) -> None:
        while (block := self._queue.get()) is not None:
            if self._failure is not None:
                continue  # drain, so that close() does not wait on a full queue
            started = time.perf_counter()
            try:
                self._write(block)
            except Exception as err:  # raised to the caller by flush() / close()
                self._failure = err
            spent = time.perf_counter() - started
            self.flushes += 1
            self.flush_s_total += spent
            self.flush_times.append((started, spent))

    def _write(self, block: dict[tuple[str, str], Rows]) -> None:
        for key, rows in block.items():
            board, kind = key
            names = self._names[key]
            entity = _entity(board, kind)
            if key not in self._named_keys:
                # Series names once per entity, so the viewer labels every line.
                rr.log(entity, rr.SeriesLines(names=list(names)), static=True,
                       recording=self._stream)  # fmt: skip
                self._named_keys.add(key)
            board_us = np.fromiter((r[0] for r in rows), np.int64, len(rows))
            seqs = np.fromiter((r[1] for r in rows), np.int64, len(rows))
            host_us = np.fromiter((r[2] for r in rows), np.int64, len(rows))
            values = np.asarray([r[3] for r in rows], dtype=np.float64)
            rr.send_columns(
                entity,
                indexes=[
                    # Whole microseconds, not float seconds: replay must match to the us.
                    rr.TimeColumn("board_time", duration=board_us.astype("timedelta64[us]")),
                    rr.TimeColumn("seq", sequence=seqs),
                    rr.TimeColumn("host_time", duration=host_us.astype("timedelta64[us]")),
                ],
                columns=rr.Scalars.columns(scalars=values.ravel()).partition(
                    [len(names)] * len(rows)
                ),
                recording=self._stream,
            )

    def close(self) -> None:
        """Write the rest, wait for the writer, and close the file."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            self._queue.put(None)
            self._writer.join()
            self._stream.flush()
            self._stream.disconnect()
        if self._failure is not None:
            raise RecordingError(f"writing {self.path.name} failed: {self._failure}")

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
