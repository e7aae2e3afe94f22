"""The recorder's end of its writer process: blocks out and reports in, with no thread.

Threads in the process that receives the datagrams share its interpreter lock: each time one
wakes (a block to feed, a report to read) the lock changes hands twice, and the loop waits
for the OS to run it again, which on a busy machine can take milliseconds. So the pipes are
non-blocking and driven from the caller's thread instead: a block goes into the pipe at once
as far as it fits, the rest when the pipe has room again (an event-loop writer callback when
a loop runs in this thread, else the next call), and reports are read whenever blocks are
sent. The pipe is enlarged where the OS allows, to hold a second or so of blocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import selectors
import subprocess
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # not a POSIX system: the pipe keeps its default size
    fcntl = None  # type: ignore[assignment]

#: The writer's input pipe is asked to hold this much (Linux allows up to 1 MB unprivileged).
PIPE_BYTES = 1 << 20
#: With an event loop running, at most this much is copied into the pipe per call (per loop
#: turn), so that a flush of several blocks never holds the loop for long; without one, a
#: call writes until the pipe is full, as nothing else would write the rest in time.
PUMP_BYTES = 1 << 16


class PipeBroken(Exception):
    """The writer stopped reading for good (it died or closed its input)."""


class WriterPipe:
    """Starts ``python -m console.rrd_writer PATH`` and talks to it without blocking.

    ``send`` queues a block; ``pump`` writes what fits; ``behind`` counts the blocks not yet
    wholly in the pipe. Reports (one JSON object per line) are parsed into ``reports``;
    other lines the writer prints (a traceback) are kept in ``diagnostics``.
    """

    def __init__(self, path: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "console.rrd_writer", str(path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        assert self.process.stdin is not None and self.process.stdout is not None
        self._in = self.process.stdin.fileno()
        self._out = self.process.stdout.fileno()
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)
        setpipe = getattr(fcntl, "F_SETPIPE_SZ", None)
        if setpipe is not None:
            with contextlib.suppress(OSError):  # a smaller pipe only means earlier waits
                fcntl.fcntl(self._in, setpipe, PIPE_BYTES)
        self._pending: deque[memoryview] = deque()
        self._partial = b""
        self._loop: asyncio.AbstractEventLoop | None = None
        self.reports: deque[dict[str, Any]] = deque()
        """Reports read and not yet taken by the recorder."""
        self.diagnostics: deque[str] = deque(maxlen=5)
        """The latest lines the writer printed that were not reports."""

    @property
    def behind(self) -> int:
        """Blocks handed to ``send`` that are not yet wholly in the pipe."""
        return len(self._pending)

    def send(self, block: bytes) -> None:
        """Queue ``block`` for the pipe (``pump`` writes it)."""
        self._pending.append(memoryview(block))

    def pump(self, limit: int | None = None) -> None:
        """Write up to ``limit`` queued bytes, less if the pipe is full; PipeBroken if the
        writer is gone. ``None``: ``PUMP_BYTES`` when an event loop runs in this thread (its
        writer callback writes the rest), else until the pipe is full."""
        if limit is None:
            limit = PUMP_BYTES if _loop_running() else sys.maxsize
        pending = self._pending
        while pending and limit > 0:
            try:
                sent = os.write(self._in, pending[0][:limit])
            except BlockingIOError:
                break
            except OSError as err:  # EPIPE: the writer is gone
                self._unwatch()
                raise PipeBroken(str(err)) from err
            limit -= sent
            if sent < len(pending[0]):
                pending[0] = pending[0][sent:]
            else:
                pending.popleft()
        if pending:
            self._watch()
        else:
            self._unwatch()

    def wait_for_room(self, behind: int, timeout_s: float) -> bool:
        """Block until at most ``behind`` blocks are queued; False if the pipe took nothing
        for ``timeout_s`` seconds. Reports keep being read (a writer blocked on a full
        report pipe would never read its input)."""
        last_progress = time.monotonic()
        while len(self._pending) > behind:
            left = last_progress + timeout_s - time.monotonic()
            if left <= 0:
                return False
            before = (len(self._pending), len(self._pending[0]))
            self._wait(selectors.EVENT_WRITE, min(left, 0.05))
            self.read_reports()
            self.pump()
            if not self._pending or (len(self._pending), len(self._pending[0])) != before:
                last_progress = time.monotonic()
        return True

    def read_reports(self) -> None:
        """Parse every complete line the writer has printed so far."""
        while True:
            try:
                data = os.read(self._out, 1 << 16)
            except BlockingIOError:
                return
            except OSError:
                return
            if not data:
                return
            self._lines(data)

    def read_to_end(self, timeout_s: float) -> bool:
        """Read reports until the writer closes its output; False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            if not self._wait(0, min(left, 0.1)):
                continue
            try:
                data = os.read(self._out, 1 << 16)
            except BlockingIOError:
                continue
            except OSError:
                return True
            if not data:
                return True
            self._lines(data)
        return False

    def _wait(self, input_events: int, timeout_s: float) -> bool:
        """Wait until the output is readable (or, with ``EVENT_WRITE``, the input takes
        bytes); True if either is ready. A selector, not ``select.select``: that one fails
        for descriptors numbered 1024 and above, which a busy console can reach."""
        with selectors.DefaultSelector() as sel:
            sel.register(self._out, selectors.EVENT_READ)
            if input_events:
                sel.register(self._in, input_events)
            return bool(sel.select(timeout_s))

    def _lines(self, data: bytes) -> None:
        *lines, self._partial = (self._partial + data).split(b"\n")
        for line in lines:
            try:
                report = json.loads(line)
            except ValueError:
                report = None
            if isinstance(report, dict):
                self.reports.append(report)
            elif line.strip():
                self.diagnostics.append(line.decode(errors="replace").strip())

    def close_input(self) -> None:
        """Close the writer's input (it sees the end of the stream)."""
        self._unwatch()
        self._pending.clear()
        assert self.process.stdin is not None
        with contextlib.suppress(OSError):
            self.process.stdin.close()

    def close_output(self) -> None:
        """Close our end of the writer's output."""
        assert self.process.stdout is not None
        with contextlib.suppress(OSError):
            self.process.stdout.close()

    def _watch(self) -> None:
        """Let the running loop (if any, in this thread) write the rest when there is room."""
        if self._loop is not None:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return  # no loop here: the next send, wait or close writes the rest
        loop.add_writer(self._in, self._writable)
        self._loop = loop

    def _unwatch(self) -> None:
        loop, self._loop = self._loop, None
        if loop is not None:
            with contextlib.suppress(RuntimeError, ValueError, OSError):  # a closed loop
                loop.remove_writer(self._in)

    def _writable(self) -> None:
        # An event-loop callback: a broken pipe is left for the recorder's next call to find
        # (the writer's exit), never raised into the loop.
        with contextlib.suppress(PipeBroken):
            self.pump()


def _loop_running() -> bool:
    """True when an asyncio event loop runs in this thread."""
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True
