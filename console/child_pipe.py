"""A child process of the console on the end of a pipe: its first message, and its end.

The console's emulator (console/emulator_process.py), the stand's controller
(console/stand_process.py) and the hop panel's controller (console/hop_panel_process.py)
each run in a process of their own and say on their pipe when they are up. This module is
all they share, and imports nothing heavy: the hop controller's process imports it too.
"""

from __future__ import annotations

from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Final

from console.errors import ConsoleError

#: How long a child may take to stop its boards and exit before it is terminated [s].
STOP_TIMEOUT_S: Final = 10.0


def first_message(
    process: BaseProcess,
    conn: Connection,
    what: str,
    timeout_s: float,
    error: Callable[[str], ConsoleError],
) -> Any:
    """The started ``process``'s first message; ``error`` (the child ended) if it sends none
    in ``timeout_s`` or sends ``{"error": ...}``."""
    try:
        ready = conn.poll(timeout_s)
        first = conn.recv() if ready else None
    except (EOFError, OSError):
        process.join(1.0)  # reaped, so that its exit code is known
        first = {"error": f"it exited (code {process.exitcode}) before it said it was ready"}
    if first is None:
        end_child(process, conn, timeout_s=0.0)  # never told to stop: no wait for it
        raise error(f"{what} did not start in {timeout_s:g} s")
    if isinstance(first, dict) and "error" in first:
        end_child(process, conn)
        raise error(f"{what} failed to start: {first['error']}")
    return first


def end_child(process: BaseProcess, conn: Connection, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """Wait up to ``timeout_s`` for ``process`` to exit, terminate it if it has not (kill it
    if that does not end it either), and close ``conn`` (idempotent)."""
    if process.pid is not None:
        process.join(timeout_s)
        if process.is_alive():
            process.terminate()
            process.join(5.0)
        if process.is_alive():  # SIGTERM handled by a loop that does not run
            process.kill()
            process.join(1.0)
    conn.close()
