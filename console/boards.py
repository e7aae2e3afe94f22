"""The boards the console talks to: discovery, the board clients, and every board action.

``BoardHub`` wraps ``drivers.client`` for the web layer: actions take a board name and
raise ``ConsoleError`` with the board's own error code and field when the board refuses
(source ``board``), or ``BOARD_TIMEOUT`` when it stays silent, so the page can show exactly
what the board said. It knows nothing about who is allowed to do what (``control.py``).

``watch`` keeps each board's online state: a board is online while its telemetry arrives
or, when it sends none (Enable Bcast off), while it answers an identity request. A board
that went quiet is asked again every second, so that one coming back (or one that was
off when the console started) is picked up without a restart.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Any, Final, TypeVar

from console.config_json import config_to_json
from console.errors import ConsoleError, UnknownBoardError
from console.fields import fault_names
from console.setpoints import SetpointGuard
from drivers.client import BoardClient, BoardNetwork, ClientOptions, TelemetryFrame, resolve_host
from drivers.discovery import discover
from drivers.errors import BoardRefused, BoardTimeout, DriverError
from drivers.messages import BoardConfig, ErrorCode, InputMode, MotorState

_log = logging.getLogger(__name__)
T = TypeVar("T")

#: A board heard from (telemetry or an answer) within this long is online [s].
OFFLINE_AFTER_S: Final = 1.0
#: How often ``watch`` looks, and how often a quiet board is asked who it is [s].
_WATCH_PERIOD_S: Final = 0.25
_PROBE_EVERY_S: Final = 1.0
#: How long the start keeps asking a silent board who it is before naming it by its address
#: (a loaded machine, an emulator still starting); the names are fixed from then on [s].
NAME_WAIT_S: Final = 2.5


@dataclass(frozen=True, slots=True)
class BoardEndpoint:
    """Where a board listens."""

    host: str
    port: int
    stop_port: int | None = None
    """The board's STOP-only port, when it has one (STOP is sent there first)."""


class BoardHub:
    """Every board client of one console, on one shared UDP socket."""

    def __init__(self, endpoints: list[BoardEndpoint], options: ClientOptions | None = None):
        if not endpoints:
            raise ConsoleError("NO_BOARDS", "the console needs at least one board endpoint")
        # Resolve now: a mistyped host fails the start with a clear error, before serving.
        for endpoint in endpoints:
            resolve_host(endpoint.host)
        self._endpoints = endpoints
        self._options = options or ClientOptions()
        self._network: BoardNetwork | None = None
        self._bind_host = "0.0.0.0"  # until ``start`` looked where the boards are
        self._clients: dict[str, BoardClient] = {}
        self._online: dict[str, bool] = {}
        self._answered: dict[str, float] = {}
        """When each board last answered a request (monotonic seconds)."""
        self._probed: dict[str, float] = {}
        self._setpoints = SetpointGuard()

    # -- lifetime ----------------------------------------------------------------------------

    async def start(self) -> None:
        """Open the socket, ask every endpoint who it is, start heartbeats, fetch configs."""
        loopback = all(resolve_host(e.host).startswith("127.") for e in self._endpoints)
        self._bind_host = "127.0.0.1" if loopback else "0.0.0.0"
        self._network = await BoardNetwork.open(self._bind_host)
        deadline = time.monotonic() + NAME_WAIT_S
        candidates = [(e.host, e.port) for e in self._endpoints]
        found = {(b.host, b.port) for b in await discover(self._network, candidates, retries=2)}
        # Every flow, panel and the twin (which needs Knee and Hip) is keyed by the names
        # found here: a board slow to answer its first requests is asked again for a while
        # rather than named by its address for the console's whole life.
        while time.monotonic() < deadline and (
            silent := [(h, p) for h, p in candidates if (resolve_host(h), p) not in found]
        ):
            found |= {(b.host, b.port) for b in await discover(self._network, silent, retries=2)}
        for endpoint in self._endpoints:
            client = self._network.board(
                endpoint.host, endpoint.port, options=self._options, stop_port=endpoint.stop_port
            )
            # Discovery made the client with its own short timeouts: ours from now on.
            client.options = self._options
            online = (client.address[0], endpoint.port) in found
            name = client.name if online else f"{endpoint.host}:{endpoint.port}"
            # Two boards may share a name (two benches called "Bench"): keep names unique.
            base, n = name, 2
            while name in self._clients:
                name, n = f"{base}#{n}", n + 1
            client.name = name
            self._clients[name] = client
            self._online[name] = online
            self._answered[name] = time.monotonic() if online else -1e9
            if not online:
                _log.warning(
                    "board at %s:%d did not answer within %g s: named %s",
                    endpoint.host, endpoint.port, NAME_WAIT_S, name,
                )  # fmt: skip
            client.start()
        for name, client in self._clients.items():
            if self._online[name]:
                try:
                    await client.request_config()
                except DriverError as err:
                    _log.warning("config request to %s failed: %s", name, err)

    async def watch(self, changed: Callable[[str, bool], None]) -> None:
        """Keep every board's online state (runs until cancelled).

        ``changed(name, online)`` is called on each change; a board that comes back has
        been asked for its config first, so the page can show what it holds.
        """
        while True:
            await asyncio.sleep(_WATCH_PERIOD_S)
            try:
                await self._look(changed)
            except Exception:  # one bad look must not end the watch
                _log.exception("board watch failed")

    async def _look(self, changed: Callable[[str, bool], None]) -> None:
        names = list(self._clients)
        alive = await asyncio.gather(*(self._alive(n) for n in names))
        for name, online in zip(names, alive, strict=True):
            if online == self._online[name]:
                continue
            client = self._clients[name]
            if online:
                try:
                    await client.request_config()
                except DriverError as err:
                    _log.warning("config request to %s failed: %s", name, err)
            elif client.holding:
                client.release()  # the board forgot us, or is not there to hold
            self._online[name] = online
            changed(name, online)

    async def _alive(self, name: str) -> bool:
        """Heard from recently, or answers an identity request now (at most once a second)."""
        client, now = self._clients[name], time.monotonic()
        latest = client.latest
        if latest is not None:
            frame_age_s = (client.network.now_us() - latest.host_time_us) * 1e-6
            if frame_age_s < OFFLINE_AFTER_S:
                return True
        if now - self._answered[name] < OFFLINE_AFTER_S:
            return True
        if now - self._probed.get(name, -1e9) < _PROBE_EVERY_S:
            return self._online[name]
        self._probed[name] = now
        try:
            await client.request_info()
        except DriverError:
            return False
        self._answered[name] = time.monotonic()
        return True

    def online(self, name: str) -> bool:
        """Whether board ``name`` was heard from lately (see ``watch``)."""
        self.client(name)
        return self._online[name]

    async def close(self) -> None:
        """Stop heartbeats and close the socket."""
        if self._network is not None:
            await self._network.close()
            self._network = None

    # -- looking up ----------------------------------------------------------------------------

    @property
    def bind_host(self) -> str:
        """The address the hub's socket binds to: loopback when every board is there."""
        return self._bind_host

    @property
    def options(self) -> ClientOptions:
        """The timing every client of the hub uses."""
        return self._options

    def endpoint(self, name: str) -> BoardEndpoint:
        """Where board ``name`` listens, as the hub reaches it (for another host to reach)."""
        client = self.client(name)
        stop = client.stop_address
        return BoardEndpoint(client.address[0], client.address[1], stop[1] if stop else None)

    @property
    def names(self) -> list[str]:
        """Board names in endpoint order."""
        return list(self._clients)

    def client(self, name: object) -> BoardClient:
        """The client of board ``name``; ``UnknownBoardError`` lists the known ones."""
        client = self._clients.get(name) if isinstance(name, str) else None
        if client is None:
            raise UnknownBoardError(str(name), self.names)
        return client

    def describe(self, name: str) -> dict[str, Any]:
        """Identity, held config and link state of one board, for the page."""
        client = self.client(name)
        info = client.info
        return {
            "name": name,
            "host": client.address[0],
            "port": client.address[1],
            "online": self._online.get(name, False),
            "firmware_version": info.firmware_version if info else None,
            "config": config_to_json(client.config) if client.config else None,
            "holding": client.holding,
        }

    # -- actions -----------------------------------------------------------------------------

    async def request_config(self, name: str) -> BoardConfig:
        """The board's config, asked now."""
        client = self.client(name)
        return await _guard("config request", client.request_config())

    async def write_config(self, name: str, config: BoardConfig) -> BoardConfig:
        """Write the whole config, then read it back so the page shows what the board holds."""
        client = self.client(name)
        await _guard("config write", client.write_config(config))
        return await _guard("config request", client.request_config())

    async def move(self, name: str) -> None:
        """Arm the board and hold it (heartbeats at the watchdog rate from now on)."""
        client = self.client(name)
        await _guard("MOVE", client.move())
        if client.latest is not None:  # MOVE holds the present position: steps count from it
            self._setpoints.armed(name, client.latest.telemetry.position)

    async def stop(self, name: str) -> None:
        """Emergency stop of one board."""
        await _guard("STOP", self.client(name).stop())

    async def clear_faults(self, name: str) -> None:
        """Clear the board's latched faults."""
        await _guard("clear faults", self.client(name).clear_faults())

    async def save_flash(self, name: str) -> None:
        """Store the board's config in its flash."""
        await _guard("save to flash", self.client(name).save_flash())

    async def load_flash(self, name: str) -> BoardConfig:
        """Apply the config stored in flash and return it as the board now holds it."""
        client = self.client(name)
        await _guard("load from flash", client.load_flash())
        return await _guard("config request", client.request_config())

    def command(
        self, name: str, mode: InputMode, position: int, torque_nm: float, pwm_offset: int
    ) -> int:
        """Send a setpoint; returns its sequence number (applied only while armed)."""
        client = self.client(name)
        if not client.holding:
            raise ConsoleError("NOT_ARMED", f"{name} is not held by this console: press MOVE first")
        self._setpoints.check(name, client.config, mode, position, torque_nm, pwm_offset)
        try:
            return client.command(
                mode, position=position, torque_nm=torque_nm, pwm_offset=pwm_offset
            )
        except DriverError as err:
            raise ConsoleError("DRIVER_ERROR", str(err)) from err

    def release_all(self) -> list[str]:
        """Stop holding every board (their watchdogs then disarm them); return which."""
        released = []
        for name, client in self._clients.items():
            if client.holding:
                client.release()
                released.append(name)
        return released

    # -- state for the page --------------------------------------------------------------------

    def frame_json(self, name: str) -> dict[str, Any] | None:
        """The latest telemetry frame of ``name`` as JSON (None before the first)."""
        frame = self.client(name).latest
        return None if frame is None else frame_json(frame)

    def counters_json(self, name: str) -> dict[str, Any]:
        """Link counters of ``name``."""
        c = self.client(name).counters()
        return {
            "frames": c.frames,
            "lost": c.lost,
            "duplicates": c.duplicates,
            "reordered": c.reordered,
            "malformed": c.malformed,
            "requests": c.requests,
            "retries": c.retries,
            "timeouts": c.timeouts,
            "refused": c.refused,
            "commands_sent": c.commands_sent,
            "rtt_last_us": round(c.rtt_us.last, 1),
            "rtt_p50_us": round(c.rtt_us.p50, 1),
            "rtt_p99_us": round(c.rtt_us.p99, 1),
        }


def frame_json(frame: TelemetryFrame) -> dict[str, Any]:
    """A telemetry frame as the page reads it: raw fields plus decoded names."""
    t = frame.telemetry
    values = asdict(t)
    values["temp_c"] = round(t.temp_c, 2)
    values["board_time_us"] = frame.board_time_us
    try:
        mode = t.mode.name
    except ValueError:
        mode = f"MODE{t.motor_state & 0xFF}"
    return {
        "seq": frame.seq,
        "host_time_us": frame.host_time_us,
        "values": values,
        "faults": fault_names(t.faults),
        "mode": mode,
        "armed": t.armed,
        "state": [s.name for s in MotorState if s.name and t.motor_state & s],
    }


async def _guard(what: str, action: Awaitable[T]) -> T:
    """Await a driver call, turning its errors into ``ConsoleError`` for the page."""
    try:
        return await action
    except BoardRefused as err:
        try:
            code = ErrorCode(err.code).name
        except ValueError:
            code = f"ERROR_{err.code}"
        raise ConsoleError(code, str(err), field=err.field, source="board") from err
    except BoardTimeout as err:
        raise ConsoleError("BOARD_TIMEOUT", str(err), source="board") from err
    except DriverError as err:
        raise ConsoleError("DRIVER_ERROR", str(err)) from err
