"""The running console: boards, dataflow graph, operator seat and browser sessions.

``ConsoleRuntime`` is built by ``create_app`` and lives for the app's lifespan. Frames go
from each board client into the graph at full rate; one broadcaster task samples the latest
state at ``telemetry_hz`` and packs it once into a binary frame (console/telemetry_wire.py)
that every session sends when its browser is ready for it, so a hundred viewers cost one
packing per tick and a slow one only skips ticks.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from backend.dataflow import Graph
from backend.observer import ObserverParams
from console.audit import AuditLog
from console.boards import OFFLINE_AFTER_S, BoardEndpoint, BoardHub
from console.config_json import config_to_json
from console.control import ControlChange, OperatorControl
from console.errors import ConsoleError
from console.flows import ConsoleFlows
from console.messages import control_message, notice_message
from console.state_store import StateStore
from console.telemetry_wire import KINDS, WINDOW, Packed, Packer
from drivers.client import ClientOptions

_log = logging.getLogger(__name__)

#: Where the page's files live (the repository's web_assets folder).
DEFAULT_ASSETS = Path(__file__).resolve().parent.parent / "web_assets"
#: Messages waiting for a slow browser before telemetry for it is skipped.
_TELEMETRY_BACKLOG = 4
_OUTBOX_SIZE = 256


@dataclass(frozen=True, slots=True)
class ConsoleSettings:
    """How to run one console."""

    endpoints: tuple[BoardEndpoint, ...]
    """The boards to talk to."""
    token: str
    """The access token of this start."""
    telemetry_hz: float = 25.0
    """Rate of telemetry pushed to browsers (the server keeps every frame)."""
    flows_hz: float = 2.0
    """Rate of the flows panel's statistics."""
    assets_dir: Path = DEFAULT_ASSETS
    client_options: ClientOptions = field(default_factory=ClientOptions)
    description: str = ""
    """What the boards are, for the page's title bar (e.g. ``emulator: bench``)."""
    audit_path: Path | None = None
    """Append-only log of every acting request (None: not kept)."""
    observer_truth: tuple[ObserverParams, ...] = ()
    """The embedded emulator's truth as observer parameters, one per endpoint (same order);
    empty for real boards. Enables the observer panel's "use emulator truth"."""
    state_dir: Path | None = None
    """Where the observer's beliefs are kept between starts (None: not kept)."""
    twin_mount: str = "free"
    """How JIMI is mounted (free, boom, stand), for the 3D twin (console/twin.py)."""
    mocap: tuple[str, int] | None = None
    """Where motion-capture datagrams arrive for the hop panel (None: no motion capture)."""
    twin_mocap: tuple[str, int] | None = None
    """Where motion-capture datagrams arrive for the 3D twin's body pose (None: guessed)."""

    def __post_init__(self) -> None:
        if not 1.0 <= self.telemetry_hz <= 100.0:
            raise ConsoleError(
                "BAD_SETTING", f"telemetry_hz must be in [1, 100], got {self.telemetry_hz}"
            )
        if self.observer_truth and len(self.observer_truth) != len(self.endpoints):
            raise ConsoleError(
                "BAD_SETTING",
                f"{len(self.observer_truth)} observer truths for {len(self.endpoints)} boards",
            )
        if not 0.1 <= self.flows_hz <= 20.0:
            raise ConsoleError("BAD_SETTING", f"flows_hz must be in [0.1, 20], got {self.flows_hz}")


class Session:
    """One browser websocket: its id, its queue of JSON messages, and the newest binary
    frame of each kind waiting for it (console/telemetry_wire.py)."""

    def __init__(self, session_id: str, client: str = "", *, telemetry: bool = True) -> None:
        self.id = session_id
        self.client = client
        """The browser's address as the server saw it (for the audit log)."""
        self.telemetry = telemetry
        """False for a page that only sends requests (a STOP button): no telemetry or flows."""
        self.outbox: asyncio.Queue[str] = asyncio.Queue(_OUTBOX_SIZE)
        self.skipped: dict[str, int] = dict.fromkeys(KINDS, 0)
        """Ticks of each kind never sent: a newer one replaced it while the browser was
        behind (latest wins)."""
        self.sent: dict[str, int] = dict.fromkeys(KINDS, 0)
        """Binary frames sent of each kind."""
        self.closed = False
        self._pending: dict[str, Packed] = {}
        self._layouts: dict[str, int] = {}
        self._seq = 0
        self._acked = 0
        self.wake = asyncio.Event()
        """Set when there may be something to send (a message, a frame, an ack)."""

    @property
    def in_flight(self) -> int:
        """Binary frames sent and not yet acknowledged by the browser."""
        return self._seq - self._acked

    @property
    def pending(self) -> int:
        """Binary frames waiting (at most one per kind)."""
        return len(self._pending)

    def offer(self, message: dict[str, Any] | str, *, droppable: bool = False) -> None:
        """Queue a JSON message; a ``droppable`` one is skipped behind a slow browser."""
        if self.closed or (droppable and not self.telemetry):
            return
        if droppable and self.outbox.qsize() >= _TELEMETRY_BACKLOG:
            return
        text = message if isinstance(message, str) else json.dumps(message)
        try:
            self.outbox.put_nowait(text)
        except asyncio.QueueFull:
            # A browser this far behind has stopped reading: stop queueing for it.
            self.closed = True
        self.wake.set()

    def offer_values(self, packed: Packed) -> None:
        """Make ``packed`` the next frame of its kind; an unsent older one is skipped."""
        if self.closed or not self.telemetry:
            return
        kind = packed.layout.kind
        if kind in self._pending:
            self.skipped[kind] += 1
        self._pending[kind] = packed
        self.wake.set()

    def ack(self, seq: int) -> None:
        """The browser has shown frame ``seq`` (and those before it)."""
        if self._acked < seq <= self._seq:
            self._acked = seq
            self.wake.set()

    def next_to_send(self) -> str | bytes | None:
        """What to send now: JSON messages first, then the newest frames while the browser
        has fewer than ``WINDOW`` unacknowledged (each after its layout, when new)."""
        if not self.outbox.empty():
            return self.outbox.get_nowait()
        if self.in_flight >= WINDOW:
            return None
        for kind, packed in self._pending.items():
            if self._layouts.get(kind) != packed.layout.layout_id:
                self._layouts[kind] = packed.layout.layout_id
                return packed.layout_text
            del self._pending[kind]
            self._seq += 1
            self.sent[kind] += 1
            return packed.frame(self._seq, self.skipped[kind])
        return None

    def to_json(self, operator: str | None) -> dict[str, Any]:
        """This session's counters, for ``/api/browsers``."""
        return {
            "session": self.id,
            "client": self.client,
            "operator": self.id == operator,
            "telemetry": self.telemetry,
            "sent": dict(self.sent),
            "skipped": dict(self.skipped),
            "in_flight": self.in_flight,
            "pending": self.pending,
            "queued_messages": self.outbox.qsize(),
        }


class ConsoleRuntime:
    """Everything the app's routes and websocket handler share."""

    def __init__(self, settings: ConsoleSettings) -> None:
        self.settings = settings
        self.hub = BoardHub(list(settings.endpoints), settings.client_options)
        self.control = OperatorControl(self._control_changed)
        self.sessions: dict[str, Session] = {}
        self.flows: ConsoleFlows | None = None
        self.truth: dict[str, ObserverParams] = {}
        """The emulator's truth per board name (empty for real boards)."""
        self._graph: Graph | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._background: set[asyncio.Task[Any]] = set()
        self._closers: list[Callable[[], Awaitable[None]]] = []
        self.audit = AuditLog(settings.audit_path)
        self.store = StateStore(settings.state_dir) if settings.state_dir else None
        self.state_notices: list[str] = []
        """Problems met loading the saved state, told to every page that connects."""
        self._saved: dict[str, ObserverParams] = {}
        self._save_lock = asyncio.Lock()
        self._packers = {kind: Packer(kind) for kind in KINDS}

    # -- lifetime ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Find the boards, build the graph, start feeding and broadcasting."""
        await self.hub.start()
        self._graph = Graph()
        self._graph.start()
        if self.settings.observer_truth:
            self.truth = dict(zip(self.hub.names, self.settings.observer_truth, strict=True))
        self.flows = ConsoleFlows(
            self._graph, self.hub.names, beliefs=self._load_beliefs(), hub=self.hub
        )
        loop = asyncio.get_running_loop()
        for name in self.hub.names:
            self._tasks.append(loop.create_task(self._feed(name), name=f"feed {name}"))
        self._tasks.append(loop.create_task(self._broadcast(), name="broadcast"))
        self._tasks.append(loop.create_task(self.hub.watch(self._online_changed), name="watch"))

    def on_stop(self, closer: Callable[[], Awaitable[None]]) -> None:
        """Have ``stop`` await ``closer`` first (a part that runs a process of its own)."""
        self._closers.append(closer)

    async def stop(self) -> None:
        """End what runs beside the console, release the boards, stop the tasks, close
        graph and socket."""
        for closer in self._closers:
            try:
                await closer()
            except Exception:  # one part that fails to close must not keep the rest open
                _log.exception("closing a part of the console failed")
        self.hub.release_all()
        for task in (*self._tasks, *self._background):
            task.cancel()
        for task in (*self._tasks, *self._background):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        if self._graph is not None:
            await self._graph.close()
        self.audit.close()
        await self.hub.close()

    # -- saved state ---------------------------------------------------------------------------

    def _load_beliefs(self) -> dict[str, ObserverParams]:
        """The saved beliefs of the boards found (others are kept in the file, not used)."""
        if self.store is None:
            return {}
        loaded = self.store.load()
        for problem in loaded.problems:
            kept = f"using {loaded.source.name}" if loaded.source else "using the defaults"
            text = f"saved observer parameters refused: {problem}; {kept}"
            _log.warning("%s", text)
            self.state_notices.append(text)
        self._saved = dict(loaded.beliefs)
        return {name: p for name, p in loaded.beliefs.items() if name in self.hub.names}

    async def save_beliefs(self) -> None:
        """Store every board's present belief; a failure is told to the pages, not raised
        (the belief is in use either way)."""
        if self.store is None or self.flows is None:
            return
        flows = self.flows
        async with self._save_lock:
            beliefs = {**self._saved, **{n: flows.params(n) for n in self.hub.names}}
            try:
                await asyncio.to_thread(self.store.save, beliefs)
            except OSError as err:
                _log.warning("observer parameters not saved: %s", err)
                self.broadcast(
                    notice_message("error", f"observer parameters in use but not saved: {err}")
                )
                return
            self._saved = beliefs

    def spawn(self, coro: Any, name: str) -> asyncio.Task[Any]:
        """Run ``coro`` in the background, keeping a reference until it ends."""
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._background.add(task)
        task.add_done_callback(self._background.discard)
        return task

    # -- sessions ------------------------------------------------------------------------------

    def open_session(self, client: str = "", *, telemetry: bool = True) -> Session:
        """A new browser session (a viewer until it takes control)."""
        session = Session(f"s-{secrets.token_hex(3)}", client, telemetry=telemetry)
        self.sessions[session.id] = session
        return session

    def close_session(self, session: Session) -> None:
        """The browser went away: if it was the operator, the boards are released."""
        session.closed = True
        self.sessions.pop(session.id, None)
        self.control.release(session.id, f"operator {session.id} disconnected")

    def broadcast(self, message: dict[str, Any], *, droppable: bool = False) -> None:
        """Send ``message`` to every session."""
        text = json.dumps(message)
        for session in list(self.sessions.values()):
            session.offer(text, droppable=droppable)

    def publish(self, message: dict[str, Any]) -> None:
        """Offer ``message`` (``telemetry`` or ``flows``) to every session as a binary frame,
        packed once for all of them."""
        packed = self._packers[message["type"]].pack(message)
        for session in list(self.sessions.values()):
            session.offer_values(packed)

    def _control_changed(self, change: ControlChange) -> None:
        # Whoever armed a board is no longer the operator: stop holding it, so that the
        # board's watchdog disarms it unless the new operator presses MOVE.
        # The released boards' heartbeats go on listening (hold clear), which never feeds a
        # watchdog, so each board disarms itself within its watchdog_ms.
        released = self.hub.release_all()
        for session in list(self.sessions.values()):
            session.offer(control_message(change.current, session.id, change.reason))
        if released:
            self.broadcast(
                notice_message(
                    "warning",
                    f"{change.reason}: released {', '.join(released)}; "
                    "the board watchdog disarms it (clear faults and MOVE to run again)",
                )
            )

    def _online_changed(self, board: str, online: bool) -> None:
        """Tell every page that ``board`` went quiet or is back (with what it holds)."""
        if online:
            config = self.hub.client(board).config
            if config is not None:
                self.broadcast({"type": "config", "board": board, "config": config_to_json(config)})
            self.broadcast(notice_message("info", f"{board} answers again: back online"))
        else:
            self.broadcast(
                notice_message(
                    "warning",
                    f"{board} is offline: nothing heard for {OFFLINE_AFTER_S:.0f} s "
                    "(asking again every second)",
                )
            )

    # -- data ----------------------------------------------------------------------------------

    async def _feed(self, name: str) -> None:
        """Every frame of board ``name`` into the graph (full rate)."""
        assert self.flows is not None
        flows = self.flows
        async with self.hub.client(name).frames() as stream:
            async for frame in stream:
                flows.push(name, frame)

    def telemetry_message(self) -> dict[str, Any]:
        """The latest state of every board, as pushed to the page."""
        assert self.flows is not None
        boards: dict[str, Any] = {}
        for name in self.hub.names:
            client = self.hub.client(name)
            latest = client.latest
            age_ms = (
                None if latest is None else (client.network.now_us() - latest.host_time_us) / 1e3
            )
            boards[name] = {
                "frame": self.hub.frame_json(name),
                "derived": self.flows.derived_json(name),
                "observer": self.flows.observer_json(name),
                "counters": {
                    **self.hub.counters_json(name),
                    "telemetry_hz": self.flows.telemetry_hz(name),
                },
                "holding": client.holding,
                "online": self.hub.online(name),
                "age_ms": None if age_ms is None else round(age_ms, 1),
            }
        return {"type": "telemetry", "boards": boards}

    async def _broadcast(self) -> None:
        """Push telemetry at ``telemetry_hz`` and flow statistics at ``flows_hz``."""
        assert self.flows is not None
        period = 1.0 / self.settings.telemetry_hz
        flows_every = max(1, round(self.settings.telemetry_hz / self.settings.flows_hz))
        tick = 0
        while True:
            await asyncio.sleep(period)
            if not self.sessions:
                continue
            try:
                self.publish(self.telemetry_message())
                if tick % flows_every == 0:
                    self.publish({"type": "flows", "flows": self.flows.flows_json()})
            except Exception:  # one bad tick must not end the page's updates
                _log.exception("telemetry broadcast failed")
            tick += 1
