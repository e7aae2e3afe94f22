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
import urllib.request
from pathlib import Path

import pytest

from backend.child_process import ChildProcess
from bench.console import wait_http
from bench.embedded import emulator_pid, run_embedded_bench
from console.emulator_process import EmulatorProcess, EmulatorProcessError
from console.observer import emulator_truth
from console.serve import announced_url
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


def _boards(url: str) -> list[dict[str, object]]:
    base, token = url.split("/?token=", 1)
    with urllib.request.urlopen(f"{base}/api/boards?token={token}", timeout=5.0) as reply:
        boards: list[dict[str, object]] = json.load(reply)["boards"]
    return boards


def _frames(url: str) -> dict[str, int]:
    return {str(b["name"]): int(b["counters"]["frames"]) for b in _boards(url)}  # type: ignore[index]


@needs_proc
def test_the_console_serves_its_boards_from_a_child_and_ctrl_c_stops_both(tmp_path: Path) -> None:
    cmd = [
        sys.executable, "-m", "console.cli", "console", "--scenario", "jimi", "--port", "0",
        "--flash-dir", str(tmp_path / "flash"), "--audit-log", str(tmp_path / "audit.log"),
        "--state-dir", str(tmp_path / "state"),
    ]  # fmt: skip
    with ChildProcess(cmd, name="the console") as console:
        url = console.ready(announced_url, START_S)
        wait_http(url)
        child = emulator_pid(console.pid)
        assert child is not None, "the console started no emulator process"
        boards = _boards(url)
        assert [b["name"] for b in boards] == ["Knee", "Hip"]
        # Each board's port is the child's socket, not the console's.
        assert {_udp_owner(int(b["port"])) for b in boards} == {child}  # type: ignore[call-overload]
        first = _frames(url)
        deadline = time.monotonic() + 20.0
        while min(n - first[k] for k, n in _frames(url).items()) < 500:
            assert time.monotonic() < deadline, "the boards' telemetry did not reach the console"
            time.sleep(0.2)
        console.proc.send_signal(signal.SIGINT)  # what Ctrl-C in `make run` sends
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
    expected = emulator_truth(EmulatorServer("bench", host="127.0.0.1", port=0, flash_dir=None))
    process = EmulatorProcess("bench", flash_dir=None)
    with process as emulator:
        ready = emulator.ready
        assert ready.truth == expected and len(ready.truth) == len(ready.endpoints) == 1
        assert [e[0] for e in ready.stop_endpoints] == [e[0] for e in ready.endpoints]
        assert ready.mocap is None and ready.twin_mocap is None  # the bench has no robot
        pid = emulator.pid
    assert pid is not None and _wait_gone(pid)
    assert process._process.exitcode == 0  # stopped when asked, not terminated


def test_a_scenario_that_cannot_start_is_refused_with_its_reason() -> None:
    refused = pytest.raises(EmulatorProcessError, match="unknown scenario 'nope'; known: ")
    with refused, EmulatorProcess("nope", flash_dir=None):
        pass
    with pytest.raises(EmulatorProcessError, match="has not started"):
        _ = EmulatorProcess("bench", flash_dir=None).ready


def test_the_embedded_bench_reports_its_keys() -> None:
    with pytest.raises(DriverError, match="seconds must be in"):
        run_embedded_bench(seconds=0.0)
    with pytest.raises(DriverError, match="scenario must be one of"):
        run_embedded_bench(seconds=1.0, scenario="moon")
    result = run_embedded_bench(seconds=1.0, scenario="bench")
    assert result["boards"] == 1 and set(result["telemetry_hz"]) == {"Bench"}
    assert result["expected_hz"] == 1000.0 and result["rate_ratio"] > 0
    assert result["lost_frames"] >= 0 and result["emulator_process"] is True
    assert set(result["cpu_percent"]) == {"console", "emulator"}
    json.dumps(result)
