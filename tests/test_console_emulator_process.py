"""``jimi console``'s own emulator runs in a child process: it serves the boards, reports what
the console needs, stops with the console (Ctrl-C or killed outright), and says why it could
not start. All of it real: spawned processes, UDP on loopback, the console's HTTP API."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.console import wait_http
from bench.embedded import boards_of, emulator_pid, run_embedded_bench
from console.emulator_process import EmulatorProcess, EmulatorProcessError
from console.observer import emulator_truth
from console.serve import start_console_process
from drivers.errors import DriverError
from sim.server import EmulatorServer

#: Bounds of every wait here [s]: starting imports MuJoCo and pinocchio in two processes.
START_S = 90.0
GONE_S = 15.0


def _gone(pid: int) -> bool:
    """True once ``pid`` has exited (a zombie not yet reaped counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _wait_gone(pid: int, timeout_s: float = GONE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while not _gone(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _udp_owner(port: int) -> int | None:
    """The process holding the loopback UDP socket bound to ``port`` (Linux /proc)."""
    inode = None
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            fields = line.split()
            if int(fields[1].split(":")[1], 16) == port:
                inode = fields[9]
    if inode is None:
        return None
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                if os.readlink(f"/proc/{pid}/fd/{fd}") == f"socket:[{inode}]":
                    return int(pid)
        except OSError:
            continue
    return None


needs_proc = pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="needs Linux /proc")


def _frames(url: str) -> dict[str, int]:
    return {str(b["name"]): int(b["counters"]["frames"]) for b in boards_of(url)}


def _wait_frames(url: str, count: int, timeout_s: float = 20.0) -> None:
    """Wait until every board has sent ``count`` more frames to the console."""
    first = _frames(url)
    deadline = time.monotonic() + timeout_s
    while min(n - first[k] for k, n in _frames(url).items()) < count:
        assert time.monotonic() < deadline, "the boards' telemetry did not reach the console"
        time.sleep(0.2)


@needs_proc
def test_the_console_serves_its_boards_from_a_child_and_ctrl_c_stops_both(tmp_path: Path) -> None:
    extra = [
        "--scenario", "jimi", "--flash-dir", str(tmp_path / "flash"),
        "--state-dir", str(tmp_path / "state"),
    ]  # fmt: skip
    console, url = start_console_process((), tmp_path / "audit.log", START_S, extra)
    with console:
        wait_http(url)
        child = emulator_pid(console.pid)
        assert child is not None, "the console started no emulator process"
        boards = boards_of(url)
        assert [b["name"] for b in boards] == ["Knee", "Hip"]
        # Each board's port is the child's socket, not the console's.
        assert {_udp_owner(int(b["port"])) for b in boards} == {child}
        _wait_frames(url, 500)
        # Ctrl-C in `make run` signals the console and its emulator (one process group): the
        # emulator ignores it and goes on until the console stops it.
        os.kill(child, signal.SIGINT)
        _wait_frames(url, 500)
        console.proc.send_signal(signal.SIGINT)
        assert console.proc.wait(GONE_S) == 130  # the shell's code for an interrupted command
        assert _wait_gone(child), "the emulator outlived the console"


@needs_proc
def test_an_emulator_whose_console_is_killed_stops_by_itself(tmp_path: Path) -> None:
    script = (
        "import sys, time\n"
        "from console.emulator_process import EmulatorProcess\n"
        "with EmulatorProcess('bench', flash_dir=None) as e:\n"
        "    print(e.pid, e.ready.endpoints[0][2], flush=True)\n"
        "    time.sleep(120)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=Path.cwd()
    )
    try:
        assert parent.stdout is not None
        line = parent.stdout.readline()
        child, port = (int(v) for v in line.split())
        assert _udp_owner(port) == child
        parent.kill()  # no chance to say stop: the child must see its pipe close
        parent.wait(GONE_S)
        assert _wait_gone(child), "an orphaned emulator kept driving its boards"
        assert _udp_owner(port) is None
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(GONE_S)


def test_it_reports_the_truth_and_stops_cleanly() -> None:
    with EmulatorServer("bench", host="127.0.0.1", port=0, flash_dir=None) as server:
        expected = emulator_truth(server)
    process = EmulatorProcess("bench", flash_dir=None)
    with process as emulator:
        ready = emulator.ready
        assert ready.truth == expected and len(ready.truth) == len(ready.endpoints) == 1
        assert [e[0] for e in ready.stop_endpoints] == [e[0] for e in ready.endpoints]
        assert ready.mocap is None and ready.twin_mocap is None  # the bench has no robot
        pid = emulator.pid
    assert pid is not None and _wait_gone(pid)
    assert process.exitcode == 0  # stopped when asked, not terminated


def test_a_scenario_that_cannot_start_is_refused_with_its_reason() -> None:
    refused = pytest.raises(EmulatorProcessError, match="unknown scenario 'nope'; known: ")
    with refused, EmulatorProcess("nope", flash_dir=None):
        pass
    with pytest.raises(EmulatorProcessError, match="has not started"):
        _ = EmulatorProcess("bench", flash_dir=None).ready


def test_a_child_that_dies_while_starting_is_reported_at_once() -> None:
    """Its end of the pipe closes with it: the console says so, with the exit code, and does
    not wait out the start timeout ("did not start in 60 s")."""
    process = EmulatorProcess("bench", flash_dir=None)
    process.start()
    assert process.pid is not None
    os.kill(process.pid, signal.SIGKILL)
    with pytest.raises(EmulatorProcessError, match=r"exited \(code -9\) before it said"):
        process.wait_ready()
    process.close()


def test_the_embedded_bench_reports_its_keys() -> None:
    with pytest.raises(DriverError, match="seconds must be in"):
        run_embedded_bench(seconds=0.0)
    with pytest.raises(DriverError, match="scenario must be one of"):
        run_embedded_bench(seconds=1.0, scenario="moon")
    result = run_embedded_bench(seconds=1.0, scenario="bench")
    assert result["boards"] == 1 and set(result["telemetry_hz"]) == {"Bench"}
    assert result["telemetry_hz"]["Bench"] > 0 and result["board_time_per_wall"] > 0
    assert result["expected_hz"] == 1000.0
    assert result["rate_ratio"] == result["telemetry_hz"]["Bench"] / 1000.0
    assert result["lost_frames"] >= 0 and result["emulator_process"] is True
    # Each process's own CPU: the console's figure is not the emulator's.
    cpu = result["cpu_percent"]
    assert set(cpu) == {"console", "emulator"} and cpu["console"] > 0 and cpu["emulator"] > 0
    json.dumps(result)
