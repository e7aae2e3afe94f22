"""Start an emulated bench board and read it the way the console does.

    python examples/01_probe_a_board.py [HOST:PORT]

With no argument an emulator is started in this process on an ephemeral loopback port.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import tempfile
from pathlib import Path

from drivers.client import connect
from sim.server import EmulatorServer


async def probe(host: str, port: int) -> None:
    async with connect(host, port) as board:
        info = await board.request_info()
        config = await board.request_config()
        frame = await board.next_frame()
        await asyncio.sleep(0.5)
        counters = board.counters()
        print(f"{info.name} (firmware {info.firmware_version}) at {host}:{port}")
        print(f"  telemetry every {config.bcast_period / 2} ms, P gain {config.pos_p_gain}")
        t = frame.telemetry
        print(f"  rotor {t.q_r_rad:+.5f} rad, link {t.q_l_rad:+.5f} rad, {t.v_supply_v:.2f} V")
        print(f"  {counters.frames} frames, {counters.lost} lost, rtt {counters.rtt_us.p50:.0f} us")


def main(argv: list[str]) -> int:
    with contextlib.ExitStack() as stack:
        if argv:
            host, _, port = argv[0].rpartition(":")
        else:
            flash = stack.enter_context(tempfile.TemporaryDirectory())
            server = stack.enter_context(EmulatorServer("bench", port=0, flash_dir=Path(flash)))
            _, host, p = server.endpoints[0]
            port = str(p)
        asyncio.run(probe(host, int(port)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
