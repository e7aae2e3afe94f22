"""Boards and plant stepped together, without sockets: the core of the UDP server and of fast
headless runs.

Each physics step, every board samples its actuator, runs its control tick and sets the
motor voltage; then the plant advances all actuators by one dt in a single ``mj_step``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drivers.messages import BoardConfig, ConfigWrite, Message, MsgType, Packet, Request
from drivers.protocol import encode
from sim.actuator import Plant
from sim.clock import Clock, ManualClock
from sim.control import FirmwareConstants
from sim.errors import ScenarioError, SimError
from sim.firmware import Address, Firmware, Send
from sim.flash import FlashStore
from sim.params import TrueParams
from sim.scenarios import ScenarioOptions, get_scenario


class Emulator:
    """A scenario's plant with one emulated board per actuator.

    ``clock`` None gives the boards a simulated clock that advances with every step (so
    watchdogs and timestamps follow simulated time). ``sample_clock`` stamps telemetry
    (default: ``clock``); see ``Firmware``. ``senders`` None collects each board's
    outgoing datagrams in ``outbox(name)``. ``options`` are the scenario's settings (checked
    against what the scenario takes).

    ``noise_seed`` None seeds board k's current-sensor noise with k, so every run of a
    scenario reads the same noise; an integer draws each board's noise anew from
    (noise_seed, k), for runs that must see independent noise (``jimi bench identify``).
    """

    def __init__(
        self,
        scenario: str = "bench",
        *,
        count: int = 1,
        params: TrueParams | None = None,
        flash_dir: Path | None = None,
        physics_hz: float = 2000.0,
        clock: Clock | None = None,
        sample_clock: Clock | None = None,
        senders: Sequence[Send] | None = None,
        constants: FirmwareConstants | None = None,
        options: ScenarioOptions | None = None,
        noise_seed: int | None = None,
    ) -> None:
        spec = get_scenario(scenario)
        self.scenario = spec.name
        self.params = params or TrueParams()
        self.names = spec.board_names(count)
        """Board names, in actuator order."""
        for name in self.names:
            if not name.isascii() or len(name) > 16:
                raise ScenarioError(f"board name {name!r} must be ASCII of at most 16 bytes")
        self.options = options or ScenarioOptions()
        """The scenario's settings beyond its name (e.g. the stand's height)."""
        self.plant: Plant = spec.plant(self.params, count, physics_hz, self.options)
        if self.plant.actuator_count != len(self.names):
            raise ScenarioError(
                f"scenario {scenario!r} built {self.plant.actuator_count} actuators "
                f"for {len(self.names)} boards"
            )
        self.dt_ns = round(self.plant.dt * 1e9)
        """The physics (and control) step [ns]."""
        self._sim_clock: ManualClock | None = None
        if clock is None:
            self._sim_clock = clock = ManualClock()
        self.clock: Clock = clock
        """The boards' clock (simulated unless one was given)."""
        if senders is not None and len(senders) != len(self.names):
            raise ScenarioError(f"{len(senders)} senders for {len(self.names)} boards")
        self._outboxes: dict[str, list[tuple[bytes, Address]]] = {n: [] for n in self.names}
        self.firmwares: tuple[Firmware, ...] = tuple(
            Firmware(
                name,
                k + 1,
                dt_s=self.plant.dt,
                clock=self.clock,
                sample_clock=sample_clock,
                send=senders[k] if senders is not None else self._collector(name),
                flash=FlashStore(flash_dir, name) if flash_dir is not None else None,
                constants=constants,
                seed=k if noise_seed is None else _board_seed(noise_seed, k),
            )
            for k, name in enumerate(self.names)
        )
        self._by_name = {fw.name: fw for fw in self.firmwares}
        for k, fw in enumerate(self.firmwares):
            fw.measure(self.plant.sense(k))
        # Bound once: the step loop runs per physics step for every board.
        self._boards = tuple((k, fw.tick) for k, fw in enumerate(self.firmwares))
        self._sense = self.plant.sense
        self._drive = self.plant.drive
        self._step_plant = self.plant.step
        self.steps = 0
        """Physics steps taken."""

    def _collector(self, name: str) -> Send:
        box = self._outboxes[name]

        def collect(data: bytes, addr: Address) -> None:
            box.append((data, addr))

        return collect

    def firmware(self, name: str) -> Firmware:
        """The board called ``name``."""
        try:
            return self._by_name[name]
        except KeyError:
            raise ScenarioError(f"no board {name!r}; boards: {list(self.names)}") from None

    def outbox(self, name: str) -> list[tuple[bytes, Address]]:
        """Take the datagrams board ``name`` sent since the last call (no senders given)."""
        box = self._outboxes[name]
        taken = box[:]
        box.clear()
        return taken

    def receive(self, index: int, data: bytes, addr: Address) -> None:
        """Deliver a datagram to board ``index``; a board that disarms opens its bridge at once."""
        fw = self.firmwares[index]
        fw.receive(data, addr)
        if not fw.bridge_on:
            self.plant.drive(index, None)

    def listened(self, now_ns: int) -> None:
        """Every board's datagrams were read up to ``now_ns`` (``Firmware.listened``)."""
        for fw in self.firmwares:
            fw.listened(now_ns)

    def step(self) -> None:
        """One control tick on every board, then one physics step."""
        sense = self._sense
        drive = self._drive
        for k, tick in self._boards:
            drive(k, tick(sense(k)))
        self._step_plant()
        self.steps += 1
        if self._sim_clock is not None:
            self._sim_clock.now_ns += self.dt_ns  # ManualClock.advance without its check

    def run_for(self, seconds: float) -> None:
        """Step as fast as possible through ``seconds`` of simulated time."""
        for _ in range(round(seconds * 1e9 / self.dt_ns)):
            self.step()


def _board_seed(noise_seed: int, board: int) -> int:
    """Board ``board``'s noise seed from the run's ``noise_seed``: distinct per board and run."""
    if noise_seed < 0:
        raise SimError(f"noise_seed must be an integer >= 0, got {noise_seed}")
    return int(np.random.SeedSequence([noise_seed, board]).generate_state(1)[0])


#: The address a ``LocalHost`` speaks from (never bound: no socket is involved).
LOCAL_HOST: Address = ("127.0.0.1", 40_000)


class LocalHost:
    """A host talking to a headless ``Emulator``: numbered, encoded datagrams straight into
    ``Emulator.receive``, so the boards see exactly what they would see over UDP."""

    __slots__ = ("address", "emulator", "seq")

    def __init__(self, emulator: Emulator, address: Address = LOCAL_HOST) -> None:
        self.emulator = emulator
        self.address = address
        self.seq = 0

    def send(self, board: int, message: Message) -> None:
        """Deliver one message to board ``board`` (its index)."""
        self.seq += 1
        self.emulator.receive(board, encode(Packet(0, self.seq, 0, message)), self.address)

    def drain(self) -> None:
        """Discard what the boards sent (a headless run that reads state, not datagrams)."""
        for name in self.emulator.names:
            self.emulator.outbox(name)

    def arm(self, board: int, config: BoardConfig) -> None:
        """Write ``config`` and MOVE; raises SimError if the board refuses to arm."""
        self.send(board, ConfigWrite(self.seq + 1, config))
        self.send(board, Request(MsgType.MOVE, self.seq + 1))
        firmware = self.emulator.firmwares[board]
        if not firmware.armed:
            raise SimError(
                f"{firmware.name} did not arm (faults 0x{firmware.faults:02x}, config "
                f"{config.validate()[2]})"
            )
