"""Which cores a benchmark's processes run on: the host's loop apart from the boards' stand-in.

On the robot the boards are hardware of their own: they never take the host's CPU. In a
benchmark the emulator stands in for them on the same machine, and when the OS puts it (or
the recorder's writer) on the core the host's loop runs on, the loop waits in the run queue
for milliseconds with its datagrams piling up. Measured on a 2-core machine, nearly every
loop turn over 2 ms was such a wait, not work. Keeping the host's loop on one core and the
boards' stand-in on the others models the real setup; the writer (the console's own process,
still on) goes with the boards, off the loop's core, as a second core of the host would
hold it. Linux only (``os.sched_setaffinity``); elsewhere, or on one core, nothing is
pinned and the report says so.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

from drivers.errors import DriverError


@dataclass(frozen=True, slots=True)
class CpuPlan:
    """The cores given to each part of a benchmark."""

    host: tuple[int, ...]
    """The host's event loop (the thread that receives the datagrams and runs the flows)."""
    boards: tuple[int, ...]
    """The emulator standing in for the boards."""
    writer: tuple[int, ...]
    """The recorder's writer process."""


def available_cpus() -> tuple[int, ...]:
    """The cores this process may run on (empty where the OS cannot say or pin)."""
    getter = getattr(os, "sched_getaffinity", None)
    if getter is None or getattr(os, "sched_setaffinity", None) is None:
        return ()
    return tuple(sorted(getter(0)))


def plan_cpus(cpus: tuple[int, ...]) -> CpuPlan | None:
    """The host's loop on the first core, the boards and the writer on the rest; None when
    there are fewer than 2 cores (nothing to keep apart)."""
    if len(cpus) < 2:
        return None
    return CpuPlan(host=cpus[:1], boards=cpus[1:], writer=cpus[1:])


def _threads(pid: int) -> list[int]:
    try:
        return [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]  # no /proc: the process's main thread only


def pin_process(pid: int, cpus: tuple[int, ...]) -> None:
    """Run every thread of process ``pid`` on ``cpus`` (threads it makes later inherit it).

    DriverError if the process is gone or the cores are refused.
    """
    if not cpus:
        raise DriverError("cannot pin a process to no core")
    done: set[int] = set()
    pinned = 0
    # A thread started while the list is walked is caught by the next walk.
    while todo := [tid for tid in _threads(pid) if tid not in done]:
        for tid in todo:
            done.add(tid)
            try:
                os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:
                continue  # that thread ended meanwhile
            except OSError as err:
                raise DriverError(f"cannot pin process {pid} to cores {cpus}: {err}") from err
            pinned += 1
    if not pinned:
        raise DriverError(f"cannot pin process {pid}: it is gone")


def process_cpus(pid: int) -> list[int]:
    """The cores any thread of process ``pid`` may run on, read back from the OS."""
    found: set[int] = set()
    for tid in _threads(pid):
        with contextlib.suppress(OSError):
            found |= os.sched_getaffinity(tid)
    return sorted(found)


@contextlib.contextmanager
def this_thread_on(cpus: tuple[int, ...]) -> Iterator[None]:
    """Run the calling thread on ``cpus`` for the block, then give it its old cores back."""
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as err:
        raise DriverError(f"cannot run the host's loop on cores {cpus}: {err}") from err
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)
