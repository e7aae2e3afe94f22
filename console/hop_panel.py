"""The console's hop panel: start and stop the balance controller, and plot its run.

``HopPanel`` is the function of a periodic flow of the console's graph, ``hop.panel``
(every ``PLOT_PERIOD_S``), added by the first ``hop_start`` like the jog's flow: each run
it broadcasts the plot samples gathered since the last one (a ``hop`` message,
docs/console-api.md) and, once a run has ended, STOPs the boards and broadcasts the final
report (``hop_report``).
The run itself ticks in the boards' receive path (console/hop_panel_run.py).

Start and stop come over the websocket (``hop_start``, ``hop_stop``) from the operator only;
everyone sees the plots. A STOP from anyone, a MOVE or a setpoint, a change of operator or a
board that stops being held ends the run at once (no command after it).
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable
from typing import Any, Final, cast

from fastapi import APIRouter

from backend.balance.errors import BalanceError
from backend.balance.gait import HOP_HEIGHT_RANGE_M, MAX_SPEED_MPS, HopCommand
from backend.dataflow import every
from console.config_json import config_to_json
from console.errors import ConsoleError
from console.fields import fault_names
from console.hop_panel_mocap import open_mocap_socket
from console.hop_panel_run import ENERGY_COLUMNS, PLOT_COLUMNS, HopSpec, PanelHop
from console.hop_run import HopRunError, check_run, hop_board_config, hop_controller, hop_params
from console.jog_actions import end_jog
from console.messages import HopStart, notice_message
from console.runtime import ConsoleRuntime, Session
from drivers.messages import Fault

#: Name of the hop panel's periodic flow in the console's graph.
HOP_FLOW: Final = "hop.panel"
#: Plot batches to the page at 30 Hz.
PLOT_PERIOD_S: Final = 1.0 / 30.0
#: The scenario the controller runs for each twin mount (the stand cannot hop).
_SCENARIO_OF_MOUNT: Final = {"boom": "boom", "free": "jimi"}
_BOARDS: Final = ("Knee", "Hip")
#: STOP latches this fault; Start clears it (any other latched fault refuses the start).
_STOP_BIT: Final = int(Fault.EMERGENCY_STOP)


class HopPanel:
    """The hop run of one console: at most one at a time, started by the operator."""

    def __init__(self, runtime: ConsoleRuntime) -> None:
        self._runtime = runtime
        self.run: PanelHop | None = None
        self.owner: str | None = None
        """The session that started the run."""
        self.last_report: dict[str, Any] | None = None
        self._starting = False
        self._finishing: asyncio.Task[dict[str, Any]] | None = None
        self._hands_off = False
        """The run was ended by STOP, MOVE or a setpoint: the panel leaves the boards alone."""

    # -- what the page reads ---------------------------------------------------------------------

    @property
    def scenario(self) -> str | None:
        """The scenario the console runs, as the controller names it (None: cannot hop)."""
        if not set(_BOARDS) <= set(self._runtime.hub.names):
            return None  # e.g. a bench: no leg to hop with
        return _SCENARIO_OF_MOUNT.get(self._runtime.settings.twin_mount)

    def status_json(self) -> dict[str, Any]:
        """What the panel shows before and between runs (``GET /api/hop``)."""
        mocap = self._runtime.settings.mocap
        run = self.run
        return {
            "scenario": self.scenario,
            "boards": list(_BOARDS),
            "mocap": None if mocap is None else f"{mocap[0]}:{mocap[1]}",
            "running": run is not None and run.ended is None,
            "run": None if run is None else run.counters_json(),
            "limits": {
                "speed_mps": [-MAX_SPEED_MPS, MAX_SPEED_MPS],
                "seconds": [1.0, 600.0],
                "hop_height_m": list(HOP_HEIGHT_RANGE_M),
            },
            "plot_columns": list(PLOT_COLUMNS),
            "energy_columns": list(ENERGY_COLUMNS),
            "last_report": self.last_report,
        }

    # -- requests --------------------------------------------------------------------------------

    async def start(self, session: Session, msg: HopStart) -> dict[str, Any]:
        """Check everything, put both boards in the hop config and MOVE, then start ticking."""
        runtime = self._runtime
        runtime.control.require(session.id, "Start hop")
        if self._starting or self.run is not None:
            raise ConsoleError("HOP_RUNNING", "a hop run is going (or ending): stop it first")
        hub = runtime.hub
        missing = [b for b in _BOARDS if b not in hub.names]
        if missing:
            raise HopRunError(
                f"hopping needs the boards {', '.join(_BOARDS)}; missing {', '.join(missing)}"
            )
        scenario = self.scenario
        if scenario is None:
            raise HopRunError(
                f"the console runs the {runtime.settings.twin_mount!r} mount; "
                "hopping needs the boom or the free robot (jimi)"
            )
        check_run(scenario, msg.seconds)
        try:
            command = HopCommand(speed_mps=msg.speed_mps, hop_height_m=msg.hop_height_m)
        except BalanceError as err:
            raise HopRunError(str(err)) from err
        address = runtime.settings.mocap
        if address is None:
            raise HopRunError(
                "no motion capture: start the console with --mocap HOST:PORT "
                "(the embedded emulator provides one)"
            )
        clients = [hub.client(b) for b in _BOARDS]
        for client in clients:
            if client.latest is None or not hub.online(client.name):
                raise HopRunError(f"{client.name} sends no telemetry: it must be online to hop")
            other = client.latest.telemetry.faults & ~_STOP_BIT
            if other:
                raise HopRunError(
                    f"{client.name} has latched faults {', '.join(fault_names(other))}: "
                    "find the cause and clear them first"
                )
        self._starting = True
        try:
            return await self._start(session, HopSpec(scenario, msg.seconds, command), address)
        finally:
            self._starting = False

    async def _start(
        self, session: Session, spec: HopSpec, address: tuple[str, int]
    ) -> dict[str, Any]:
        runtime, hub = self._runtime, self._runtime.hub
        sea = hop_params().hyposea
        # Building the rigid-body model takes a while: off the event loop.
        ctrl = await asyncio.to_thread(hop_controller, spec.scenario, sea, spec.command, None)
        sock = open_mocap_socket(address)
        try:
            if runtime.flows is not None:
                for board in _BOARDS:
                    runtime.flows.set_goal(board, None)
            end_jog(runtime, list(_BOARDS), "the hop run took over")
            for board in _BOARDS:
                latest = hub.client(board).latest
                assert latest is not None  # checked by start
                if latest.telemetry.faults & _STOP_BIT:
                    # The last run's STOP (or anyone's): pressing Start again means to go on.
                    await hub.clear_faults(board)
                latest = hub.client(board).latest
                assert latest is not None  # checked by start
                config = await hub.write_config(board, hop_board_config(latest.telemetry.position))
                runtime.broadcast(
                    {"type": "config", "board": board, "config": config_to_json(config)}
                )
            await asyncio.gather(*(hub.move(b) for b in _BOARDS))
            if not runtime.control.is_operator(session.id):
                hub.release_all()
                raise ConsoleError("NOT_OPERATOR", "control changed while starting; released")
            while True:  # motion capture from before the start is stale
                try:
                    sock.recv(256)
                except BlockingIOError:
                    break
        except BaseException:
            sock.close()
            raise
        knee, hip = (hub.client(b) for b in _BOARDS)
        run = PanelHop(spec, ctrl, knee, hip, sea, sock)
        self.run, self.owner, self.last_report = run, session.id, None
        run.start()
        runtime.broadcast({"type": "hop", "running": True, "started": True, **_empty()})
        return {
            "scenario": spec.scenario,
            "seconds": spec.seconds,
            "command": {
                "speed_mps": spec.command.speed_mps,
                "hop_height_m": spec.command.hop_height_m,
            },
            "mocap": f"{address[0]}:{address[1]}",
        }

    async def stop(self, session: Session) -> dict[str, Any]:
        """End the run now and STOP both boards (operator only)."""
        self._runtime.control.require(session.id, "Stop hop")
        run = self.run
        if run is None:
            raise ConsoleError("NO_HOP_RUN", "no hop run to stop")
        run.end(f"stopped by {session.id}")
        result = await self._conclude(run)
        if result["stop_error"]:
            raise ConsoleError("STOP_FAILED", result["stop_error"])
        return {"stopped": result["stopped"], "report": result["report"]}

    def end(self, reason: str) -> None:
        """End the run at once without touching the boards (STOP, MOVE or a setpoint does)."""
        if self.run is not None and self.run.end(reason):
            self._hands_off = True

    # -- the periodic flow -----------------------------------------------------------------------

    def __call__(self) -> int:
        """Broadcast what the run gathered; finish an ended run. Returns the plot samples sent."""
        run = self.run
        if run is None:
            return 0
        if run.ended is None and not self._runtime.control.is_operator(self.owner or ""):
            run.end(f"{self.owner} is no longer the operator")
        plot, energy = run.take_plot()
        sent = len(plot["t"])
        if sent or energy["hop"]:
            # Not droppable: a gap would tear the plots (30 small messages a second).
            self._runtime.broadcast(
                {"type": "hop", "running": run.ended is None, "plot": plot, "energy": energy}
            )
        if run.ended is not None:
            self._conclude(run)
        return sent

    def _conclude(self, run: PanelHop) -> asyncio.Task[dict[str, Any]]:
        """The one task that finishes ``run`` (STOP unless hands off, then the report)."""
        if self._finishing is None:
            self._finishing = self._runtime.spawn(self._end_run(run), "hop end")
        return self._finishing

    async def _end_run(self, run: PanelHop) -> dict[str, Any]:
        stopped: list[str] = []
        stop_error = None
        if not self._hands_off:
            try:
                stopped = await self._stop_boards()
            except ConsoleError as err:
                stop_error = str(err)
        report = await asyncio.to_thread(run.report)
        self.run, self.owner, self.last_report = None, None, report
        self._finishing, self._hands_off = None, False
        runtime = self._runtime
        plot, energy = run.take_plot()
        runtime.broadcast({"type": "hop", "running": False, "plot": plot, "energy": energy})
        runtime.broadcast({"type": "hop_report", "reason": run.ended, "report": report})
        if stop_error:
            runtime.broadcast(notice_message("error", f"hop run ended: {stop_error}"))
        return {"stopped": stopped, "report": report, "stop_error": stop_error}

    async def _stop_boards(self) -> list[str]:
        """STOP both boards (as the STOP button does); a board that fails is named."""
        hub = self._runtime.hub
        results = await asyncio.gather(*(hub.stop(b) for b in _BOARDS), return_exceptions=True)
        failed = [
            f"{b}: {r}"
            for b, r in zip(_BOARDS, results, strict=True)
            if isinstance(r, BaseException)
        ]
        if failed:
            raise ConsoleError("STOP_FAILED", f"STOP not acknowledged: {'; '.join(failed)}")
        return list(_BOARDS)


def _empty() -> dict[str, Any]:
    return {"plot": {c: [] for c in PLOT_COLUMNS}, "energy": {c: [] for c in ENERGY_COLUMNS}}


def hop_panel(runtime: ConsoleRuntime) -> HopPanel:
    """The console's hop panel, adding its flow to the graph on first use."""
    flows = runtime.flows
    if flows is None:
        raise ConsoleError("NOT_STARTED", "the console is still starting")
    graph = flows.graph
    if HOP_FLOW in graph:
        return cast(HopPanel, graph[HOP_FLOW].fn)
    panel = HopPanel(runtime)
    graph.flow(panel, trigger=every(PLOT_PERIOD_S), name=HOP_FLOW)
    return panel


def refuse_while_hopping(runtime: ConsoleRuntime, boards: Iterable[str], action: str) -> None:
    """Raise HOP_RUNNING if a hop run moves any of ``boards``: a second source of setpoints
    would fight the controller, and quietly ending a run mid-flight drops the robot. STOP,
    MOVE and a setpoint command still end the run (they are explicit)."""
    flows = runtime.flows
    if flows is None or HOP_FLOW not in flows.graph:
        return
    panel = cast(HopPanel, flows.graph[HOP_FLOW].fn)
    moving = sorted(set(boards) & set(_BOARDS))
    if panel.run is not None and panel.run.ended is None and moving:
        raise ConsoleError(
            "HOP_RUNNING",
            f"{action} refused: a hop run moves {', '.join(moving)}; stop the hop run first",
        )


def end_hop(runtime: ConsoleRuntime, boards: Iterable[str], reason: str) -> None:
    """End a hop run at once if it moves any of ``boards`` (STOP, MOVE or a setpoint took over)."""
    flows = runtime.flows
    if flows is not None and HOP_FLOW in flows.graph and set(boards) & set(_BOARDS):
        cast(HopPanel, flows.graph[HOP_FLOW].fn).end(reason)


def hop_router(runtime: ConsoleRuntime) -> APIRouter:
    """``GET /api/hop``: the panel's scenario, limits, motion capture and last report."""
    router = APIRouter()

    @router.get("/api/hop")
    async def api_hop() -> dict[str, Any]:
        """What the hop panel can run and what the last run reported."""
        flows = runtime.flows
        if flows is not None and HOP_FLOW in flows.graph:
            return cast(HopPanel, flows.graph[HOP_FLOW].fn).status_json()
        # Never started: no flow is added for a page that only looks.
        return HopPanel(runtime).status_json()

    return router
