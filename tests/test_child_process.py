"""The one ready-wait of the project's child processes (backend.child_process): real children
(``python -c``), each ended within a second or two."""

from __future__ import annotations

import sys

import pytest

from backend.child_process import ChildProcess, ChildProcessStartError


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
