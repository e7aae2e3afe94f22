"""``jimi bench ws``: the main page's binary telemetry frames against the JSON they replace.

An emulator of JIMI (Knee and Hip) and a console run in this process; one websocket client
reads ``/ws`` for ``seconds``, acknowledging every frame as the page does, then stalls
(reads nothing) for a second as a frozen tab would. Reported: frames received per second,
bytes per frame against the JSON text of the same message, CPU time to pack one message
against ``json.dumps`` of it (this process, ``time.process_time``: wall clock on a shared
machine is noise), and what the server skipped and held for the stalled client.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from websockets.sync.client import connect

from console.auth import new_token
from console.boards import BoardEndpoint
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from console.telemetry_wire import Packer, ack_bytes, decode_frame
from sim.server import EmulatorServer

#: Packings timed per figure.
_REPEAT = 2000


def run_ws_bench(seconds: float = 3.0) -> dict[str, Any]:
    """Run the benchmark; the JSON report (units in the keys)."""
    token = new_token()
    with (
        tempfile.TemporaryDirectory() as flash,
        EmulatorServer(scenario="jimi", host="127.0.0.1", port=0, flash_dir=Path(flash)) as emu,
    ):
        endpoints = tuple(BoardEndpoint(h, p) for _, h, p in emu.endpoints)
        with ConsoleServer(ConsoleSettings(endpoints, token), port=0) as server:
            return _measure(server, token, seconds)


def _measure(server: ConsoleServer, token: str, seconds: float) -> dict[str, Any]:
    ws = connect(f"ws://{server.host}:{server.port}/ws?token={token}", proxy=None)
    layouts: dict[str, dict[str, Any]] = {}
    frames: list[tuple[int, dict[str, Any]]] = []
    try:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                data = ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(data, str):
                msg = json.loads(data)
                if msg["type"] == "layout":
                    layouts[msg["kind"]] = msg
                continue
            frame = decode_frame(data, layouts)
            ws.send(ack_bytes(frame.seq))
            if frame.kind == "telemetry":
                frames.append((len(data), frame.message))
        # A frozen tab: nothing read, nothing acknowledged, for a second.
        time.sleep(1.0)
        stalled = _session(server, token)
    finally:
        ws.close()
    if not frames:
        raise RuntimeError("no telemetry frame arrived from the console")
    size, message = frames[-1]
    packer = Packer("telemetry")
    t0 = time.process_time()
    for _ in range(_REPEAT):
        packer.pack(message)
    pack_s = time.process_time() - t0
    t0 = time.process_time()
    for _ in range(_REPEAT):
        json.dumps(message)
    dumps_s = time.process_time() - t0
    return {
        "boards": sorted(message["boards"]),
        "seconds": seconds,
        "telemetry_frames_per_s": round(len(frames) / seconds, 1),
        "frame_bytes": size,
        "json_bytes": len(json.dumps(message)),
        "numbers_per_frame": len(layouts["telemetry"]["numbers"]),
        "texts_per_frame": len(layouts["telemetry"]["texts"]),
        "pack_cpu_us": round(pack_s / _REPEAT * 1e6, 1),
        "json_dumps_cpu_us": round(dumps_s / _REPEAT * 1e6, 1),
        "stalled_1s": {
            "skipped_ticks": stalled["skipped"]["telemetry"],
            "frames_in_flight": stalled["in_flight"],
            "frames_waiting": stalled["pending"],
            "json_messages_queued": stalled["queued_messages"],
        },
    }


def _session(server: ConsoleServer, token: str) -> dict[str, Any]:
    reply = httpx.get(f"{server.base_url}/api/browsers", params={"token": token}, timeout=5)
    (session,) = reply.json()["browsers"]
    found: dict[str, Any] = session
    return found
