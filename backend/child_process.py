"""The one way the project starts a process it talks to: run a command, wait for its ready
line, and fail with what it said on stderr.

The emulator (``jimi emulate``), the console (``jimi console``) and the lossy link
(``sim.link_process``) each announce themselves on stdout once they listen: a JSON record
per board, the console's URL, the link's endpoints. ``ChildProcess`` reads that stdout line by
line in a thread (so a child that keeps printing never blocks on a full pipe), keeps the last
lines of its stderr (echoed to ours, as an inherited stderr would be) for the error when it
exits or stays silent, and ends it with terminate, then kill.

Errors are ``ChildProcessStartError`` (a ``BackendError``); a caller whose room has its own
family wraps it. Stdout lines nobody takes are kept up to ``STDOUT_LINES``, the oldest
dropped: a child that keeps printing after its ready line costs no growing memory.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from types import TracebackType
from typing import IO, Any, Final, TypeVar

from backend.errors import BackendError

T = TypeVar("T")

#: Lines of a child's stderr kept for the error message.
STDERR_LINES: Final = 30
#: Lines of a child's stdout kept until read (the oldest are dropped beyond it).
STDOUT_LINES: Final = 1000
#: How long an ended child may take to exit after terminate before it is killed [s].
END_GRACE_S: Final = 5.0


class ChildProcessStartError(BackendError):
    """A child process exited, or said nothing usable, before its ready line."""


class ChildProcess:
    """A command run as a child process whose stdout lines are read by a thread.

    ``name`` is what error messages call it (e.g. "the emulator"). ``stdin=True`` opens a pipe
    for ``send``; otherwise the child's stdin is closed (``/dev/null``).
    """

    def __init__(
        self,
        cmd: Sequence[str],
        *,
        name: str,
        env: Mapping[str, str] | None = None,
        stdin: bool = False,
        echo_stderr: bool = True,
    ) -> None:
        self.name = name
        self.cmd = tuple(cmd)
        self._lines: deque[str | None] = deque(maxlen=STDOUT_LINES)
        self._arrived = threading.Condition()
        self._stderr: deque[str] = deque(maxlen=STDERR_LINES)
        self._echo = echo_stderr
        self._eof = False
        try:
            self.proc = subprocess.Popen(
                self.cmd,
                stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                bufsize=1,
                env=dict(env) if env is not None else None,
            )
        except OSError as err:
            raise ChildProcessStartError(f"cannot start {name} ({self.cmd[0]}): {err}") from err
        stdout, stderr = self.proc.stdout, self.proc.stderr
        if stdout is None or stderr is None:  # never: both are pipes (narrows the types)
            raise ChildProcessStartError(f"{name} has no stdout or stderr pipe")
        self._readers = [
            threading.Thread(
                target=self._read_stdout, args=(stdout,), name=f"{name}-out", daemon=True
            ),
            threading.Thread(
                target=self._read_stderr, args=(stderr,), name=f"{name}-err", daemon=True
            ),
        ]
        for reader in self._readers:
            reader.start()

    @property
    def pid(self) -> int:
        """The child's process id."""
        return self.proc.pid

    def _put(self, line: str | None) -> None:
        with self._arrived:
            self._lines.append(line)
            self._arrived.notify()

    def _read_stdout(self, stream: IO[str]) -> None:
        try:
            with contextlib.suppress(OSError, ValueError):  # a stream ``end`` let go of
                for line in stream:
                    self._put(line.rstrip("\n"))
        finally:
            self._put(None)  # end of file: the child closed stdout or exited
            with contextlib.suppress(OSError, ValueError):
                stream.close()

    def _read_stderr(self, stream: IO[str]) -> None:
        try:
            with contextlib.suppress(OSError, ValueError):
                for line in stream:
                    self._stderr.append(line.rstrip("\n"))
                    if self._echo:
                        sys.stderr.write(line)
        finally:
            with contextlib.suppress(OSError, ValueError):
                stream.close()

    def stderr_tail(self) -> str:
        """The last lines the child wrote to stderr."""
        return "\n".join(list(self._stderr))

    @property
    def at_end(self) -> bool:
        """True once ``line`` has returned the end of the child's stdout."""
        return self._eof

    def line(self, timeout_s: float) -> str | None:
        """The next line of the child's stdout; None after ``timeout_s`` or at its end."""
        if self._eof:
            return None
        with self._arrived:
            if not self._arrived.wait_for(lambda: self._lines, max(0.0, timeout_s)):
                return None
            line = self._lines.popleft()
        if line is None:
            self._eof = True
        return line

    def send(self, line: str) -> None:
        """Write one line to the child's stdin (``ChildProcessStartError`` if it is gone)."""
        stdin = self.proc.stdin
        if stdin is None:
            raise ChildProcessStartError(f"{self.name} was started without a stdin pipe")
        try:
            stdin.write(line + "\n")
            stdin.flush()
        except (OSError, ValueError) as err:
            raise ChildProcessStartError(self.failure(f"cannot be written to ({err})")) from err

    def ready(self, parse: Callable[[str], T | None], timeout_s: float) -> T:
        """Read stdout until ``parse`` makes something of a line (not None) and return it.

        A child that exits, closes its stdout or stays silent for ``timeout_s`` is ended and
        ``ChildProcessStartError`` says which, with the last lines of its stderr.
        """
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            line = self.line(left)
            if line is None:
                if not self._eof:
                    break  # silent until the deadline
                self.end()  # its stderr is complete once it has exited
                raise ChildProcessStartError(self.failure("exited before it was ready"))
            try:
                value = parse(line)
            except BaseException:
                self.end()  # a caller's parser failing must not leave the child running
                raise
            if value is not None:
                return value
        self.end()
        raise ChildProcessStartError(self.failure(f"was not ready within {timeout_s:g} s"))

    def failure(self, what: str) -> str:
        """A message: this child ``what``, its exit status, command and stderr's last lines."""
        code = self.proc.poll()
        status = "" if code is None else f" (exit status {code})"
        tail = self.stderr_tail()
        said = f"; its stderr ends:\n{tail}" if tail else "; it wrote nothing to stderr"
        return f"{self.name} {what}{status}: {' '.join(self.cmd)}{said}"

    def end(self, grace_s: float = END_GRACE_S) -> int | None:
        """Terminate the child, kill it if it has not exited within ``grace_s``; its exit
        status (idempotent)."""
        proc = self.proc
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc.stdin is not None:
            # A broken pipe to an exited child: nothing left to flush.
            with contextlib.suppress(OSError):
                proc.stdin.close()
        for reader, stream in zip(self._readers, (proc.stdout, proc.stderr), strict=True):
            reader.join(1.0)
            if reader.is_alive() and stream is not None:
                _let_go(stream)  # a grandchild still holds the pipe open
        return proc.returncode

    def __enter__(self) -> ChildProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.end()


def _let_go(stream: IO[str]) -> None:
    """Release our end of a pipe a reader thread is blocked on, without waiting for it.

    ``close`` would wait for the reader's lock, and closing the descriptor would let the
    reader read a reused number. Pointing the descriptor at /dev/null drops our hold on the
    pipe; the reader's pending read ends when the pipe does, its next read sees the end of
    file and the reader closes the stream.
    """
    with contextlib.suppress(OSError, ValueError):
        null = os.open(os.devnull, os.O_RDONLY)
        try:
            os.dup2(null, stream.fileno())
        finally:
            os.close(null)


def json_record(line: str, key: str) -> dict[str, Any] | None:
    """``line`` as a JSON object if it is one holding ``key`` (a ready line), else None."""
    try:
        record = json.loads(line)
    except ValueError:
        return None
    return record if isinstance(record, dict) and key in record else None
