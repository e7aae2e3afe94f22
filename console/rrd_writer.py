"""The writer process of a recording: blocks of rows in on stdin, an .rrd file out.

``python -m console.rrd_writer FILE.rrd`` is started by ``console.recorder.Recorder``. It
reads blocks framed as a little-endian u32 header length, a JSON header (board, kind, series
names, rows) and the rows as raw little-endian arrays: int64 (board_time_us, seq,
host_time_us) per row, then float64 values per row. A header length of 0 ends the file.
It reports on stdout, a JSON object per line: ``{"wrote": [started, seconds]}`` per block
(``time.perf_counter``, the system's monotonic clock, shared with the parent) and
``{"failed": MESSAGE}`` once if anything goes wrong (it then drains its input to the end).

A process of its own because rerun's Arrow conversion and encoding cost several ms of CPU
per block, and a thread doing it would share the interpreter lock with the loop that
receives the datagrams.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import sys
import time
from typing import TYPE_CHECKING, Any, BinaryIO, Final, TextIO

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    import rerun as rr

APPLICATION_ID: Final = "jimi-console"
#: Layout version of what the recorder writes; a reader refuses others.
FORMAT: Final = 1
HEADER_LEN: Final = struct.Struct("<I")
#: A header longer than this is not one of ours.
MAX_HEADER_BYTES: Final = 1 << 16


def entity(board: str, kind: str) -> str:
    """The entity path of a board's series."""
    return f"boards/{board}/{kind}"


def encode_block(
    board: str,
    kind: str,
    names: tuple[str, ...],
    index: NDArray[np.int64],
    values: NDArray[np.float64],
) -> list[bytes | memoryview]:
    """One block as the pieces to write, in order (the arrays are not copied)."""
    header = json.dumps(
        {"board": board, "kind": kind, "names": list(names), "rows": len(index)}
    ).encode()
    return [
        HEADER_LEN.pack(len(header)),
        header,
        memoryview(np.ascontiguousarray(index, "<i8")).cast("B"),
        memoryview(np.ascontiguousarray(values, "<f8")).cast("B"),
    ]


def _read_exactly(source: BinaryIO, size: int) -> bytes:
    data = source.read(size)
    if len(data) != size:
        raise EOFError(f"the block ended after {len(data)} of {size} bytes")
    return data


def _read_block(source: BinaryIO) -> tuple[dict[str, Any], NDArray[np.int64], NDArray[Any]]:
    """The next block, or a header of ``{}`` at the end marker."""
    (size,) = HEADER_LEN.unpack(_read_exactly(source, HEADER_LEN.size))
    if size == 0:
        return {}, np.empty((0, 3), np.int64), np.empty((0, 0))
    if size > MAX_HEADER_BYTES:
        raise ValueError(f"a block header of {size} bytes (at most {MAX_HEADER_BYTES})")
    header = json.loads(_read_exactly(source, size))
    rows, width = int(header["rows"]), len(header["names"])
    index = np.frombuffer(_read_exactly(source, rows * 3 * 8), "<i8").reshape(rows, 3)
    values = np.frombuffer(_read_exactly(source, rows * width * 8), "<f8").reshape(rows, width)
    return header, index, values


def write_block(
    stream: rr.RecordingStream,
    header: dict[str, Any],
    index: NDArray[np.int64],
    values: NDArray[np.float64],
    named: set[str],
) -> None:
    """Send one block to the recording as columns (names logged once per entity)."""
    import rerun as rr  # imported by run() first: cached

    path = entity(str(header["board"]), str(header["kind"]))
    names = [str(n) for n in header["names"]]
    if path not in named:
        # Series names once per entity, so the viewer labels every line.
        rr.log(path, rr.SeriesLines(names=names), static=True, recording=stream)
        named.add(path)
    rr.send_columns(
        path,
        indexes=[
            # Whole microseconds, not float seconds: replay must match to the us.
            rr.TimeColumn("board_time", duration=index[:, 0].astype("timedelta64[us]")),
            rr.TimeColumn("seq", sequence=index[:, 1]),
            rr.TimeColumn("host_time", duration=index[:, 2].astype("timedelta64[us]")),
        ],
        columns=rr.Scalars.columns(scalars=values.ravel()).partition([len(names)] * len(index)),
        recording=stream,
    )


def _report(out: TextIO, **what: Any) -> None:
    out.write(json.dumps(what) + "\n")
    out.flush()


def run(path: str, source: BinaryIO, out: TextIO) -> int:
    """Write the blocks of ``source`` to ``path`` until the end marker; 0, or 1 on failure."""
    # Imported here, not at the top: rerun starts threads on import, and they must inherit
    # the priority main() set (the recorder imports this module for encode_block only).
    import rerun as rr

    failed = False
    stream = rr.RecordingStream(APPLICATION_ID)
    try:
        stream.save(path)
        rr.log("recording", rr.TextDocument(f"jimi recording format {FORMAT}"), static=True,
               recording=stream)  # fmt: skip
    except Exception as err:  # reported to the parent, which raises it
        _report(out, failed=f"cannot open {path}: {err}")
        failed = True
    named: set[str] = set()
    while True:
        try:
            header, index, values = _read_block(source)
        except (EOFError, ValueError, KeyError, TypeError) as err:
            if not failed:
                _report(out, failed=f"a broken block from the recorder: {err}")
            return 1
        if not header:
            break
        if failed:
            continue  # drain, so that the parent never blocks on a full pipe
        started = time.perf_counter()
        try:
            write_block(stream, header, index, values, named)
        except Exception as err:
            _report(out, failed=f"{type(err).__name__}: {err}")
            failed = True
            continue
        _report(out, wrote=[started, time.perf_counter() - started])
    try:
        stream.flush()
        stream.disconnect()
    except Exception as err:
        _report(out, failed=f"closing {path}: {err}")
        return 1
    return 1 if failed else 0


def main() -> int:
    """Entry point: ``python -m console.rrd_writer FILE.rrd``."""
    if len(sys.argv) != 2:
        sys.stderr.write("usage: python -m console.rrd_writer FILE.rrd (blocks on stdin)\n")
        return 2
    _yield_the_cpu()
    return run(sys.argv[1], sys.stdin.buffer, sys.stdout)


#: How much lower the writer's scheduling priority is than its parent's.
NICENESS: Final = 5


def _yield_the_cpu() -> None:
    """Lower this process's priority, every thread of it, before rerun starts its own.

    The writer only has to keep up on average (the recorder queues seconds of blocks), while
    the loop that receives the datagrams must run the moment a frame lands: on a machine
    with few cores, a block's several ms of encoding would otherwise take a core from it.
    On Linux a priority is per thread and new threads inherit it; numpy's are already up.
    """
    target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + NICENESS)
    try:
        threads = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: this thread, and those started from now on
        threads = [0]
    for tid in threads:
        # Where that is not allowed, the writer still works, only at the same priority.
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, target)


if __name__ == "__main__":
    sys.exit(main())
