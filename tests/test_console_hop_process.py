"""The hop panel's controller in a process of its own (console/hop_panel_process.py): it holds
the boards itself, the console refuses to fight it, and neither a killed controller nor a
console that stops leaves a board armed or a process behind.

Real parts throughout: the boom emulator over loopback UDP with its motion capture, the
console server, the controller's child process. The emulated boards' own state (``armed``,
``holder``, ``faults``) is the judge.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from bench.hop_panel import run_hop_panel_bench
from console.serve import ConsoleServer
from drivers.errors import DriverError
from drivers.messages import Fault
from tests.console_harness import WsClient
from tests.test_console_hop import hop_console, hop_emulator, plot_samples

_STOP = int(Fault.EMERGENCY_STOP)


def _parent_of(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _controllers() -> list[str]:
    """This process's spawned children, zombies included, as "pid state" (not through
    ``multiprocessing.active_children``, which would reap them and hide a console that
    does not)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                comm, rest = f.read().split(" (", 1)[1].rsplit(")", 1)
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read()
        except OSError:
            continue
        state, parent = rest.split()[:2]
        spawned = b"spawn_main" in cmdline or (state == "Z" and comm.startswith("python"))
        if int(parent) == os.getpid() and spawned:
            found.append(f"{entry} {state}")
    return found


def _operator(server: ConsoleServer) -> WsClient:
    """A page on ``server`` that has taken control."""
    operator = WsClient(server)
    assert operator.request("take_control")["ok"]
    return operator


def _wait_for(predicate: object, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def test_the_controller_holds_the_boards_and_the_console_does_not_fight_it(
    tmp_path: Path,
) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        firmwares = emu.emulator.firmwares
        operator = _operator(server)
        config = operator.request("request_config", board="Knee")["result"]["config"]
        console_side = {addr for fw in firmwares for addr in fw.subscribers}
        started = operator.request("hop_start", seconds=30, timeout=20)
        assert started["ok"], started
        pid = started["result"]["controller_pid"]
        assert pid != os.getpid() and _parent_of(pid) == os.getpid()
        assert len(plot_samples(operator, 5.0, enough=3).get("t", [])) >= 3
        # The boards' holder is the child's own socket, not the console's.
        holders = {fw.holder for fw in firmwares}
        assert all(fw.armed for fw in firmwares) and None not in holders
        assert not holders & console_side, (holders, console_side)
        # A second source of setpoints is refused before it reaches a board; the run goes on.
        for kind, fields in (
            ("move", {"board": "Knee"}),
            ("command", {"board": "Hip", "mode": "POSITION", "position": 0}),
            ("write_config", {"board": "Knee", "config": config}),
            ("load_flash", {"board": "Hip"}),
        ):
            reply = operator.request(kind, **fields)
            assert not reply["ok"] and reply["error"]["code"] == "HOP_RUNNING", (kind, reply)
        assert {fw.holder for fw in firmwares} == holders and all(fw.armed for fw in firmwares)
        stopped = operator.request("hop_stop", timeout=15)
        assert stopped["ok"], stopped
        report = stopped["result"]["report"]
        assert report["controller_process"]["pid"] == pid
        assert report["controller_process"]["cpu_s"] > 0
        assert not any(fw.armed for fw in firmwares)
        _wait_for(lambda: not _controllers(), 15.0, "the controller's process did not exit")


def test_a_run_that_ends_by_itself_stops_both_boards_and_sends_nothing_after(
    tmp_path: Path,
) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        firmwares = emu.emulator.firmwares
        operator = _operator(server)
        # Only the controller commands the boards, and only while they are armed: a command
        # that left it after its run ended would reach a disarmed board and count as ignored.
        ignored = [fw.counters().rx_ignored for fw in firmwares]
        assert operator.request("hop_start", seconds=3, timeout=20)["ok"]
        pushed = operator.wait(lambda m: m["type"] == "hop_report", timeout=15)
        # Either end is the run's own (the boom and the console share this busy process).
        assert pushed["reason"] in ("3 s done", "the controller gave up (fallen)"), pushed
        # STOPped (the controller's own STOP, then the console's), never left to a watchdog.
        for fw in firmwares:
            assert not fw.armed and fw.faults & _STOP, fw.faults
            assert not fw.faults & int(Fault.WATCHDOG), fw.faults
        assert [fw.counters().rx_ignored for fw in firmwares] == ignored
        time.sleep(0.2)
        assert [fw.counters().rx_ignored for fw in firmwares] == ignored


def test_a_stop_of_one_board_stops_the_other_too(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        operator = _operator(server)
        assert operator.request("hop_start", seconds=30, timeout=20)["ok"]
        assert len(plot_samples(operator, 5.0, enough=3).get("t", [])) >= 3
        assert operator.request("stop", board="Knee", timeout=5)["ok"]
        pushed = operator.wait(lambda m: m["type"] == "hop_report", timeout=10)
        assert "STOP" in pushed["reason"]
        hip = emu.firmware("Hip")
        # The run's STOP reached the Hip too: its 500 ms watchdog did not have to trip.
        assert not hip.armed and hip.faults & _STOP, hip.faults
        assert not hip.faults & int(Fault.WATCHDOG), hip.faults


def test_start_refuses_boards_the_console_holds_and_moves_nothing(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        operator = _operator(server)
        assert operator.request("move", board="Knee")["ok"]  # as before a jog
        reply = operator.request("hop_start", seconds=30, timeout=20)
        assert not reply["ok"] and reply["error"]["code"] == "HOP_RUN", reply
        assert "Knee is armed by this console" in reply["error"]["message"]
        assert "STOP it first" in reply["error"]["message"]
        knee, hip = emu.firmware("Knee"), emu.firmware("Hip")
        assert knee.armed and not knee.faults and not hip.armed  # the refusal changed nothing
        assert not _controllers()
        assert operator.request("stop", board="Knee", timeout=5)["ok"]
        # At once: Start judges a frame from after its request, not one queued before the STOP.
        started = operator.request("hop_start", seconds=30, timeout=20)
        assert started["ok"], started["error"]  # after the STOP, Start clears it and goes
        assert operator.request("hop_stop", timeout=15)["ok"]


def test_a_stop_while_start_writes_the_config_ends_the_start(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        operator = _operator(server)
        # Boards with a latched STOP, as after a run: Start clears it first.
        assert operator.request("stop", board=None, timeout=5)["ok"]
        operator.board_state(lambda s: not s["frame"]["armed"], board="Knee", timeout=5.0)
        # Start's clears and config writes take round trips to the boards; the STOP lands
        # among them (each request runs in a task of its own), and may reach a board just
        # before Start's clear wipes its bit: the start must end all the same.
        operator.send_raw(json.dumps({"type": "hop_start", "id": "go", "seconds": 30}))
        operator.send_raw(json.dumps({"type": "stop", "board": None, "id": "halt"}))
        reply = operator.wait(lambda m: m["type"] == "reply" and m["id"] == "go", timeout=20)
        assert not reply["ok"] and reply["error"]["code"] == "HOP_ENDED", reply
        assert "STOP" in reply["error"]["message"]
        assert not _controllers()
        time.sleep(0.2)
        assert not any(fw.armed for fw in emu.emulator.firmwares)


def test_a_stop_while_the_controller_starts_ends_the_start(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        operator = _operator(server)
        operator.send_raw(json.dumps({"type": "hop_start", "id": "go", "seconds": 30}))
        # The STOP comes while the controller's process imports (it takes most of a second),
        # before it holds the boards: the start ends, as a STOP ends a run.
        _wait_for(lambda: bool(_controllers()), 20.0, "the controller never started")
        operator.send_raw(json.dumps({"type": "stop", "board": None, "id": "halt"}))
        reply = operator.wait(lambda m: m["type"] == "reply" and m["id"] == "go", timeout=20)
        assert not reply["ok"] and reply["error"]["code"] == "HOP_ENDED", reply
        assert "STOP" in reply["error"]["message"], reply
        _wait_for(lambda: not _controllers(), 10.0, "the ended controller's process lingers")
        assert not any(fw.armed for fw in emu.emulator.firmwares)
        started = operator.request("hop_start", seconds=30, timeout=20)
        assert started["ok"], started["error"]  # nothing was left behind
        assert operator.request("hop_stop", timeout=15)["ok"]


@pytest.mark.parametrize("when", ["spawned", "moved"])
def test_a_console_that_stops_while_its_controller_starts_leaves_nothing_armed(
    tmp_path: Path, when: str
) -> None:
    with hop_emulator(tmp_path / "flash") as (emu, settings):
        firmwares = emu.emulator.firmwares
        with ConsoleServer(settings, port=0) as server:
            operator = _operator(server)
            operator.send_raw(json.dumps({"type": "hop_start", "id": "h", "seconds": 30}))
            # The console stops while its controller imports, or the moment it has MOVEd.
            deadline = time.monotonic() + 20.0
            while not (
                _controllers()
                if when == "spawned"
                else any(fw.holder is not None for fw in firmwares)
            ):
                assert time.monotonic() < deadline, f"the controller never {when}"
                time.sleep(0.001)
        _wait_for(lambda: not _controllers(), 15.0, "the controller outlived its console")
        for fw in firmwares:
            assert not fw.armed, fw.name
            assert not fw.faults & int(Fault.WATCHDOG), (fw.name, fw.faults)
            if when == "moved":  # its own STOP, before it exited
                assert fw.faults & _STOP, (fw.name, fw.faults)


def test_a_killed_controller_ends_the_run_and_the_console_stops_the_boards(
    tmp_path: Path,
) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        firmwares = emu.emulator.firmwares
        operator = _operator(server)
        started = operator.request("hop_start", seconds=30, timeout=20)
        assert started["ok"], started
        assert len(plot_samples(operator, 5.0, enough=3).get("t", [])) >= 3
        os.kill(started["result"]["controller_pid"], signal.SIGKILL)
        pushed = operator.wait(lambda m: m["type"] == "hop_report", timeout=10)
        assert "exit code -9" in pushed["reason"], pushed["reason"]
        assert "error" in pushed["report"]  # the report died with the controller
        # The console's STOP, well before the boards' 500 ms watchdog would have tripped.
        for fw in firmwares:
            assert not fw.armed and fw.faults & _STOP, fw.faults
            assert not fw.faults & int(Fault.WATCHDOG), fw.faults
        assert not _controllers()
        again = operator.request("hop_start", seconds=30, timeout=20)
        assert again["ok"], again  # the panel starts over with a new controller
        assert again["result"]["controller_pid"] != started["result"]["controller_pid"]
        assert operator.request("hop_stop", timeout=15)["ok"]


def test_a_console_that_stops_mid_run_leaves_the_boards_stopped_and_no_controller(
    tmp_path: Path,
) -> None:
    with hop_emulator(tmp_path / "flash") as (emu, settings):
        with ConsoleServer(settings, port=0) as server:
            operator = _operator(server)
            started = operator.request("hop_start", seconds=30, timeout=20)
            assert started["ok"], started
            assert len(plot_samples(operator, 5.0, enough=3).get("t", [])) >= 3
            assert all(fw.armed for fw in emu.emulator.firmwares)
        # The server has stopped: its controller STOPped the boards and is gone.
        for fw in emu.emulator.firmwares:
            assert not fw.armed and fw.faults & _STOP, fw.faults
        assert not _controllers()


def test_a_controller_that_cannot_start_moves_nothing(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash") as (server, emu):
        operator = _operator(server)
        host, port = server.settings.mocap or ("", 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
            taken.bind((host, port))  # someone else listens where the motion capture arrives
            reply = operator.request("hop_start", seconds=30, timeout=20)
        assert not reply["ok"] and reply["error"]["code"] == "HOP_RUN", reply
        assert "cannot listen for motion capture" in reply["error"]["message"]
        assert not any(fw.armed for fw in emu.emulator.firmwares)
        _wait_for(lambda: not _controllers(), 5.0, "the failed controller's process lingers")
        started = operator.request("hop_start", seconds=30, timeout=20)
        assert started["ok"], started["error"]  # the address is free again: nothing was left
        assert operator.request("hop_stop", timeout=15)["ok"]


def test_the_hop_panel_bench_reports_its_keys() -> None:
    with pytest.raises(DriverError, match="seconds must be in"):
        run_hop_panel_bench(seconds=1.0)
    with pytest.raises(DriverError, match="scenario must be one of"):
        run_hop_panel_bench(seconds=2.0, scenario="stand")
    with pytest.raises(DriverError, match="runs must be in"):
        run_hop_panel_bench(seconds=2.0, runs=0)
    result = run_hop_panel_bench(seconds=2.0, scenario="boom", runs=1)
    (run,) = result["runs"]
    assert set(run) == {
        "fell", "ended", "seconds", "hop_hz", "stance_fraction", "control_hz", "stale_share",
        "start_s", "error",
    }  # fmt: skip
    assert run["control_hz"] > 0 and 0.0 <= run["stale_share"] < 1.0 and run["start_s"] > 0
    assert result["completed"] == (not run["fell"] and run["seconds"] >= 1.96)
    assert result["completed_ratio"] == result["completed"]
    assert result["control_hz_median"] == run["control_hz"]
    # Three processes, each its own figure: the controller's comes from its own report.
    cpu = result["cpu_percent"]
    assert set(cpu) == {"console", "emulator", "controller"}
    assert all(value is not None and value > 0 for value in cpu.values()), cpu
    json.dumps(result)
