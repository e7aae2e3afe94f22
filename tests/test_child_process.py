"""The one ready-wait of the project's child processes (backend.child_process): real children
(``python -c``), each ended within a second or two."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time

import pytest

from backend.child_process import STDOUT_LINES, ChildProcess, ChildProcessStartError
from backend.errors import BackendError


def _python(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def _number(line: str) -> int | None:
    return int(line) if line.isdigit() else None


def test_ready_skips_other_lines_and_the_rest_stays_readable() -> None:
    code = "import sys, time\nprint('starting'); print(42); print('after', flush=True)\n"
    code += "for line in sys.stdin: print(line.upper(), end='', flush=True)"
    with ChildProcess(_python(code), name="the echo", stdin=True) as child:
        assert child.ready(_number, 10.0) == 42
        assert child.line(5.0) == "after"
        child.send("ping")
        assert child.line(5.0) == "PING"
    assert child.proc.returncode is not None  # ended on leaving the block


def test_a_child_that_exits_first_fails_with_its_stderr() -> None:
    code = "import sys; print('no port: address in use', file=sys.stderr); sys.exit(3)"
    child = ChildProcess(_python(code), name="the board", echo_stderr=False)
    with pytest.raises(ChildProcessStartError) as err:
        child.ready(_number, 10.0)
    text = str(err.value)
    assert "the board exited before it was ready (exit status 3)" in text
    assert "no port: address in use" in text


def test_a_silent_child_is_ended_after_the_timeout() -> None:
    child = ChildProcess(_python("import time; time.sleep(60)"), name="the sleeper")
    with pytest.raises(ChildProcessStartError, match=r"was not ready within 0\.5 s"):
        child.ready(_number, 0.5)
    assert child.proc.poll() is not None  # terminated, not left behind


def test_end_kills_a_child_that_ignores_terminate() -> None:
    code = "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    code += "print(1, flush=True)\ntime.sleep(60)"
    child = ChildProcess(_python(code), name="the stubborn")
    assert child.ready(_number, 10.0) == 1
    assert child.end(grace_s=0.3) == -9  # SIGKILL after the grace


def test_a_parser_that_raises_ends_the_child() -> None:
    def refuse(line: str) -> int | None:
        raise ValueError(f"cannot parse {line!r}")

    child = ChildProcess(_python("import time; print('x', flush=True); time.sleep(60)"), name="p")
    with pytest.raises(ValueError, match="cannot parse 'x'"):
        child.ready(refuse, 10.0)
    assert child.proc.poll() is not None  # ended, not left running


def test_end_lets_go_of_a_pipe_a_grandchild_still_holds() -> None:
    code = "import subprocess, sys\n"
    code += "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
    code += "print(p.pid, flush=True)"
    child = ChildProcess(_python(code), name="the parent")
    grandchild = child.ready(_number, 10.0)
    try:
        assert child.proc.stdout is not None
        pipe = os.fstat(child.proc.stdout.fileno()).st_ino
        child.end()
        held = set()
        for fd in os.listdir("/proc/self/fd"):
            with contextlib.suppress(OSError):
                held.add(os.stat(f"/proc/self/fd/{fd}").st_ino)
        assert pipe not in held  # our end is released though the grandchild keeps its own
    finally:
        os.kill(grandchild, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while child._readers[0].is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not child._readers[0].is_alive()  # its reader saw the end and stopped


def test_unread_stdout_is_bounded_to_the_latest_lines() -> None:
    code = f"for i in range({STDOUT_LINES * 3}): print(i)"
    child = ChildProcess(_python(code), name="the chatterer")
    child.proc.wait(30)
    child._readers[0].join(30)
    lines = []
    while (line := child.line(1.0)) is not None:
        lines.append(int(line))
    assert lines == list(range(STDOUT_LINES * 2 + 1, STDOUT_LINES * 3))  # and the end mark
    child.end()


def test_its_error_belongs_to_the_backend_family() -> None:
    assert issubclass(ChildProcessStartError, BackendError)
