"""bench.affinity: the boards' stand-in is kept off the host loop's core, and it is told."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from bench.affinity import (
    CpuPlan,
    available_cpus,
    pin_process,
    plan_cpus,
    process_cpus,
    this_thread_on,
)
from drivers.errors import DriverError

CPUS = available_cpus()
needs_two_cores = pytest.mark.skipif(len(CPUS) < 2, reason="needs 2 cores and sched_setaffinity")

# A child with a second thread, started before it says it is ready.
TWO_THREADS = (
    "import sys, threading\n"
    "threading.Thread(target=sys.stdin.read, daemon=True).start()\n"
    "print('ready', flush=True)\n"
    "sys.stdin.read()\n"
)


def test_the_loop_gets_the_first_core_and_the_rest_go_to_the_boards_and_the_writer() -> None:
    assert plan_cpus(()) is None and plan_cpus((3,)) is None
    assert plan_cpus((0, 1)) == CpuPlan(host=(0,), boards=(1,), writer=(1,))
    assert plan_cpus((2, 5, 7)) == CpuPlan(host=(2,), boards=(5, 7), writer=(5, 7))


@needs_two_cores
def test_every_thread_of_a_process_is_pinned_and_read_back() -> None:
    child = subprocess.Popen(
        [sys.executable, "-c", TWO_THREADS],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None and child.stdout.readline() == "ready\n"
        threads = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(threads) >= 2
        assert process_cpus(child.pid) == list(CPUS)
        pin_process(child.pid, CPUS[1:])
        assert process_cpus(child.pid) == list(CPUS[1:])
        assert all(os.sched_getaffinity(t) == set(CPUS[1:]) for t in threads)
    finally:
        child.kill()
        child.wait()
    with pytest.raises(DriverError, match="gone"):
        pin_process(child.pid, CPUS[1:])
    with pytest.raises(DriverError, match="no core"):
        pin_process(os.getpid(), ())


@needs_two_cores
def test_the_calling_thread_gets_its_cores_back() -> None:
    before = os.sched_getaffinity(0)
    with this_thread_on(CPUS[:1]):
        assert os.sched_getaffinity(0) == {CPUS[0]}
    assert os.sched_getaffinity(0) == before
    with pytest.raises(DriverError, match="cores"), this_thread_on((max(CPUS) + 4096,)):
        pass
    assert os.sched_getaffinity(0) == before
