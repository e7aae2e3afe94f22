"""Boards that stop answering are shown offline and picked up again when they answer, with
no console restart: a board silenced by a blackout of its link, and an emulator stopped and
started again on the same port."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

from console.boards import BoardEndpoint, BoardHub
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from sim.server import EmulatorServer
from tests.console_harness import TOKEN, WsClient, linked_console

#: Generous bounds for a loaded machine (offline shows after ~1 s, pickup takes ~1 s).
WAIT_S = 15.0


def test_a_silenced_board_goes_offline_and_comes_back(tmp_path: Path) -> None:
    with linked_console(tmp_path / "flash") as (server, _emu, link):
        ws = WsClient(server)
        try:
            seq = ws.board_state(lambda b: b["online"])["frame"]["seq"]
            link.blackout(True)
            ws.wait(lambda m: m["type"] == "notice" and "Bench is offline" in m["message"], WAIT_S)
            state = ws.board_state(lambda b: not b["online"])
            assert state["age_ms"] > 900
            link.blackout(False)
            ws.wait(lambda m: m["type"] == "notice" and "back online" in m["message"], WAIT_S)
            # Telemetry flows again: newer frames than before the blackout, and fresh.
            back = ws.board_state(lambda b: b["online"] and b["age_ms"] < 200, timeout=WAIT_S)
            assert back["frame"]["seq"] > seq
        finally:
            ws.close()


def test_a_restarted_emulator_is_picked_up_again(tmp_path: Path) -> None:
    flash = tmp_path / "flash"
    first = EmulatorServer(scenario="bench", host="127.0.0.1", port=0, flash_dir=flash)
    first.start()
    _, host, port = first.endpoints[0]
    settings = ConsoleSettings((BoardEndpoint(host, port),), TOKEN)
    try:
        with ConsoleServer(settings, port=0) as server:
            ws = WsClient(server)
            try:
                assert ws.board_state(lambda b: b["online"])["frame"] is not None
                # Long enough that the new board's numbers stay far below the old one's.
                ws.board_state(lambda b: b["frame"]["seq"] > 3_000, timeout=WAIT_S)
                first.stop()
                state = ws.board_state(lambda b: not b["online"], timeout=WAIT_S)
                boards = ws.request("ping")  # the console itself carries on
                assert boards["ok"] and state["frame"] is not None
                with EmulatorServer(scenario="bench", host=host, port=port, flash_dir=flash):
                    config = ws.wait(lambda m: m["type"] == "config", WAIT_S)
                    assert config["board"] == "Bench"
                    ws.board_state(lambda b: b["online"], timeout=WAIT_S)
                    # Fresh telemetry from the new board at once: its numbers start at 1 again
                    # on a restarted clock, which the driver takes for a reboot.
                    fresh = ws.board_state(lambda b: b["age_ms"] < 200, timeout=WAIT_S)
                    assert fresh["frame"]["seq"] < state["frame"]["seq"]
            finally:
                ws.close()
    finally:
        first.stop()


def test_a_board_off_at_start_is_picked_up_when_it_answers(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # free now; nobody listens on it below until started
    settings = ConsoleSettings((BoardEndpoint("127.0.0.1", port),), TOKEN)
    with ConsoleServer(settings, port=0) as server:
        ws = WsClient(server)
        try:
            name = f"127.0.0.1:{port}"  # never answered: named by its address
            (board,) = ws.welcome["boards"]
            assert board["name"] == name and not board["online"] and board["config"] is None
            flash = tmp_path / "flash"
            with EmulatorServer(scenario="bench", host="127.0.0.1", port=port, flash_dir=flash):
                config = ws.wait(lambda m: m["type"] == "config", WAIT_S)
                assert config["board"] == name and config["config"]["bcast_period"] > 0
                state = ws.board_state(lambda b: b["online"], board=name, timeout=WAIT_S)
                assert state["frame"]["values"]["v_supply_mv"] > 20_000
        finally:
            ws.close()


async def test_boards_slow_to_answer_at_start_keep_their_names(tmp_path: Path) -> None:
    # JIMI's Knee and Hip bound but silent for 1 s (an emulator still starting): the first
    # discovery (about 0.6 s) misses them; asked again, they are named by their own names, so
    # the twin, which needs Knee and Hip, finds them (not a board named by its address).
    server = EmulatorServer(scenario="jimi", host="127.0.0.1", port=0, flash_dir=tmp_path)
    starter = threading.Timer(1.0, server.start)
    starter.start()
    hub = BoardHub([BoardEndpoint(h, p) for _, h, p in server.endpoints])
    try:
        await hub.start()
        assert hub.names == [name for name, _, _ in server.endpoints] == ["Knee", "Hip"]
        assert all(hub.online(name) for name in hub.names)
    finally:
        starter.join()
        await hub.close()
        server.stop()
