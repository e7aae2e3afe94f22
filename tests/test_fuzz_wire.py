"""100,000 malformed datagrams to each side of the wire: all refused, counted, harmless.

Every datagram goes through a real socket on 127.0.0.1. To the emulator, the fuzz comes from
the very socket of the host that holds the armed board (the worst case: the watchdog's own
peer), mixed with stale and duplicated commands. To the driver, it comes from a socket the
driver knows as a board, while the real emulated board keeps streaming.
"""

from __future__ import annotations

import asyncio
import random
import socket
import time
from pathlib import Path

from drivers import protocol
from drivers.client import BoardNetwork, ClientOptions
from drivers.messages import (
    Ack,
    BoardConfig,
    Command,
    ConfigReport,
    ConfigWrite,
    InputMode,
    MsgType,
    Packet,
    Request,
    Telemetry,
)
from sim.server import EmulatorServer
from tests.malformed import malformed

COUNT = 100_000
# Small bursts: each datagram costs ~1 KiB of socket buffer, and a loss would go uncounted.
BURST = 100


async def _until(predicate, timeout_s: float = 5.0, show=None) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not reached in time: {show() if show else ''}")
        await asyncio.sleep(0.002)


async def test_emulator_refuses_and_counts_every_malformed_or_stale_datagram(
    tmp_path: Path,
) -> None:
    rng = random.Random(2026)
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        name, host, port = server.endpoints[0]
        network = await BoardNetwork.open("127.0.0.1")
        try:
            client = network.board(host, port, name=name, options=ClientOptions())
            client.start()
            await client.next_frame(2.0)
            await client.move()
            first = client.latest
            assert first is not None
            hold_at = first.telemetry.position
            applied = client.command(InputMode.POSITION, position=hold_at)
            await _until(lambda: client.latest.telemetry.last_cmd_seq == applied)  # type: ignore[union-attr]
            state = client.latest.telemetry  # type: ignore[union-attr]

            seeds = [
                protocol.encode(Packet(0, applied + 1, 0, m))
                for m in (
                    Command(InputMode.POSITION, hold_at + 10**6, 0.0, 0),
                    Command(InputMode.TORQUE, 0, 5.0, 0),
                    ConfigWrite(77, BoardConfig(pos_p_gain=1)),
                    Request(MsgType.STOP, 78),
                    Request(MsgType.CLEAR_FAULTS, 79),
                )
            ]
            duplicate = protocol.encode(
                Packet(0, applied, 0, Command(InputMode.POSITION, hold_at + 10**6, 0.0, 0))
            )
            base_malformed, base_stale = state.rx_malformed, state.rx_stale
            sent_malformed = sent_stale = 0
            while sent_malformed + sent_stale < COUNT:
                for _ in range(BURST):
                    roll = rng.random()
                    if roll < 0.02:
                        network.send(duplicate, client.address)
                        sent_stale += 1
                    elif roll < 0.04:
                        stale_seq = (applied - rng.randrange(1, 1000)) & protocol.U32
                        old = protocol.encode(
                            Packet(0, stale_seq, 0, Command(InputMode.PWM, 0, 0.0, 9000))
                        )
                        network.send(old, client.address)
                        sent_stale += 1
                    else:
                        network.send(malformed(rng, seeds), client.address)
                        sent_malformed += 1
                # Pace by the board's own counters so that no datagram is lost to a full buffer.
                target = (base_malformed + sent_malformed, base_stale + sent_stale)
                await _until(
                    lambda t=target: (
                        (  # type: ignore[misc]
                            client.latest.telemetry.rx_malformed,  # type: ignore[union-attr]
                            client.latest.telemetry.rx_stale,  # type: ignore[union-attr]
                        )
                        == t
                    ),
                    show=lambda t=target: (t, client.latest.telemetry),  # type: ignore[misc, union-attr]
                )
            after = client.latest.telemetry  # type: ignore[union-attr]
            assert after.rx_malformed - base_malformed == sent_malformed
            assert after.rx_stale - base_stale == sent_stale
            # Nothing changed the motor's state: still armed, same mode, target, command, config.
            assert after.armed and after.faults == 0
            assert after.mode is InputMode.POSITION
            assert after.req_targ_pos == state.req_targ_pos == hold_at
            assert after.last_cmd_seq == applied
            assert (await client.request_config()).pos_p_gain == BoardConfig().pos_p_gain
            # Valid traffic continues.
            moved = client.command(InputMode.POSITION, position=hold_at + 1000)
            await _until(lambda: client.latest.telemetry.last_cmd_seq == moved)  # type: ignore[union-attr]
            assert client.counters().lost == 0
            await client.stop()
        finally:
            await network.close()


async def test_driver_refuses_and_counts_every_malformed_datagram(tmp_path: Path) -> None:
    rng = random.Random(1982)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        name, host, port = server.endpoints[0]
        network = await BoardNetwork.open("127.0.0.1")
        try:
            real = network.board(host, port, name=name)
            real.start()
            await real.next_frame(2.0)
            fake = network.board(*attacker.getsockname(), name="fake")
            telemetry = real.latest.telemetry  # type: ignore[union-attr]
            seeds = [
                protocol.encode(Packet(1, 5, 0, m))
                for m in (
                    telemetry,
                    ConfigReport(3, BoardConfig()),
                    Ack(4, MsgType.MOVE, 0, 255),
                )
            ]
            valid = protocol.encode(Packet(1, 1_000, 0, telemetry))
            attacker.sendto(valid, network.local_address)
            await _until(lambda: fake.counters().frames == 1)
            real_before = real.counters()
            sent_malformed = sent_stale = 0
            while sent_malformed + sent_stale < COUNT:
                for _ in range(BURST):
                    roll = rng.random()
                    if roll < 0.02:
                        attacker.sendto(valid, network.local_address)  # duplicate seq
                        sent_stale += 1
                    elif roll < 0.04:
                        old = Packet(
                            1, (1_000 - rng.randrange(1, 5000)) & protocol.U32, 0, telemetry
                        )
                        attacker.sendto(protocol.encode(old), network.local_address)
                        sent_stale += 1
                    else:
                        attacker.sendto(malformed(rng, seeds), network.local_address)
                        sent_malformed += 1
                target = (sent_malformed, sent_stale)
                await _until(
                    lambda t=target: (
                        (  # type: ignore[misc]
                            fake.counters().malformed,
                            fake.counters().duplicates + fake.counters().reordered,
                        )
                        == t
                    )
                )
            counters = fake.counters()
            assert counters.malformed == sent_malformed
            assert counters.duplicates + counters.reordered == sent_stale
            assert counters.frames == 1
            assert fake.latest is not None and fake.latest.seq == 1_000
            reasons = dict(counters.malformed_by_reason)
            assert {"too_short", "bad_checksum", "bad_version", "bad_length", "bad_value"} <= set(
                reasons
            )
            # The real board's stream went on untouched.
            real_after = real.counters()
            assert real_after.frames > real_before.frames
            assert real_after.malformed == 0 and real_after.lost == 0
            assert (await real.request_config()) == BoardConfig()
        finally:
            await network.close()
            attacker.close()


def test_malformed_generator_only_yields_refused_datagrams() -> None:
    rng = random.Random(5)
    seed = protocol.encode(Packet(1, 1, 0, Telemetry(*([0] * 6), 1.0, *([0] * 17))))
    for _ in range(2000):
        data = malformed(rng, [seed])
        try:
            protocol.decode(data)
        except protocol.ProtocolError:
            continue
        raise AssertionError(f"generator produced a valid datagram {data.hex()}")
