"""The console's hop panel: start and stop the balance controller, and plot its run.

``HopPanel`` is the function of a periodic flow of the console's graph, ``hop.panel``
(every ``PLOT_PERIOD_S``), added by the first ``hop_start`` like the jog's flow: each run
it broadcasts the plot samples gathered since the last one (a ``hop`` message,
docs/console-api.md) and, once a run has ended, STOPs the boards and broadcasts the final
report (``hop_report``).
The run itself ticks in a process of its own (console/hop_panel_process.py), on its own
clients of the boards, as ``jimi hop``'s controller does (console/hop_panel_run.py).

Start and stop come over the websocket (``hop_start``, ``hop_stop``) from the operator only;
everyone sees the plots. A STOP from anyone, a change of operator, a fault or a board that
stops being held ends the run: the panel tells the controller to end, and the STOP (the
panel's own, or the one that ended it) disarms the boards at once whatever the controller
still sends. MOVE, setpoints, config and the jog on a hopping board are refused.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterable
from typing import Any, Final, cast

from fastapi import APIRouter

from backend.balance.errors import BalanceError
from backend.balance.gait import HOP_HEIGHT_RANGE_M, MAX_SPEED_MPS, HopCommand
from backend.dataflow import every
from console.config_json import config_to_json
from console.errors import ConsoleError
from console.fields import fault_names
from console.hop_panel_process import HopBoards, HopProcess
from console.hop_panel_run import ENERGY_COLUMNS, PLOT_COLUMNS, HopSpec, empty_columns
from console.hop_setup import HopRunError, check_run, hop_board_config
from console.jog_actions import end_jog
from console.messages import HopStart, notice_message
from console.runtime import ConsoleRuntime, Session
from drivers.client import TelemetryFrame
from drivers.errors import DriverError
from drivers.messages import Fault

#: Name of the hop panel's periodic flow in the console's graph.
HOP_FLOW: Final = "hop.panel"
#: Plot batches to the page at 30 Hz.
PLOT_PERIOD_S: Final = 1.0 / 30.0
#: The scenario the controller runs for each twin mount (the stand cannot hop).
_SCENARIO_OF_MOUNT: Final = {"boom": "boom", "free": "jimi"}
_BOARDS: Final = ("Knee", "Hip")
#: How long Start waits for a frame of each board from now on [s].
_FRESH_FRAME_S: Final = 1.0
#: STOP latches this fault; Start clears it (any other latched fault refuses the start).
_STOP_BIT: Final = int(Fault.EMERGENCY_STOP)


class HopPanel:
    """The hop run of one console: at most one at a time, started by the operator."""

    def __init__(self, runtime: ConsoleRuntime) -> None:
        self._runtime = runtime
        self.run: HopProcess | None = None
        self.owner: str | None = None
        """The session that started the run."""
        self.last_report: dict[str, Any] | None = None
        self._starting = False
        self._finishing: asyncio.Task[dict[str, Any]] | None = None
        self._hands_off = False
        """The run was ended by a STOP of both boards: the panel leaves them alone."""
        self._pending: HopProcess | None = None
        """The run whose controller is starting (``run`` once it holds the boards)."""
        self._start_ended: str | None = None
        """Why the start going was ended (a STOP) before its controller existed."""
        self._closing = False

    # -- what the page reads ---------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """A run is starting or going: nothing else may move its boards."""
        return self._starting or (self.run is not None and self.run.ended is None)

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
        """Check everything, put both boards in the hop config, and start the controller's
        process, which MOVEs them and ticks."""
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
        for board in _BOARDS:
            if hub.client(board).latest is None or not hub.online(board):
                raise HopRunError(f"{board} sends no telemetry: it must be online to hop")
        self._start_ended = None
        self._starting = True
        try:
            # A frame from now, not the latest: one read just before a STOP was handled
            # would say armed, or miss the STOP bit that Start must clear.
            frames = {board: await self._fresh_frame(board) for board in _BOARDS}
            for board, frame in frames.items():
                _check_board(board, frame, hub.client(board).holding)
            return await self._start(
                session, HopSpec(scenario, msg.seconds, command), address, frames
            )
        finally:
            self._starting = False

    async def _fresh_frame(self, board: str) -> TelemetryFrame:
        """The next frame of ``board`` (``HopRunError`` if none comes within a second)."""
        try:
            return await self._runtime.hub.client(board).next_frame(_FRESH_FRAME_S)
        except DriverError as err:
            raise HopRunError(f"{board} sends no telemetry: it must be online to hop") from err

    async def _start(
        self,
        session: Session,
        spec: HopSpec,
        address: tuple[str, int],
        frames: dict[str, TelemetryFrame],
    ) -> dict[str, Any]:
        runtime, hub = self._runtime, self._runtime.hub
        self._check_start()  # a STOP while the frames came
        if runtime.flows is not None:
            for board in _BOARDS:
                runtime.flows.set_goal(board, None)
        end_jog(runtime, list(_BOARDS), "the hop run took over")
        for board in _BOARDS:
            if frames[board].telemetry.faults & _STOP_BIT:
                # The last run's STOP (or anyone's): pressing Start again means to go on.
                await hub.clear_faults(board)
                self._check_start()  # a STOP meanwhile stands, though the clear wiped its bit
            # Disarmed, the rotor stays where the frame had it.
            position = frames[board].telemetry.position
            config = await hub.write_config(board, hop_board_config(position))
            runtime.broadcast({"type": "config", "board": board, "config": config_to_json(config)})
            self._check_start()
        boards = HopBoards(
            bind_host=hub.bind_host,
            knee=hub.endpoint("Knee"),
            hip=hub.endpoint("Hip"),
            options=hub.options,
            mocap=address,
        )
        run = HopProcess(spec, boards)
        self._pending = run  # ended by a STOP or the console's stop from here on
        try:
            try:
                # The child builds the controller, reaches the boards and MOVEs them.
                await run.start()
            except ConsoleError as err:
                # It may have MOVEd them before it failed (killed, say): leave neither armed.
                with contextlib.suppress(ConsoleError):
                    await self._stop_boards()
                # Ended from here (a STOP, the console stopping) before it held the boards:
                # that is why it failed, and what the page is told.
                if self._closing:
                    raise ConsoleError(
                        "STOPPING", "the console is stopping: no hop run starts"
                    ) from err
                if run.ended is not None:
                    raise ConsoleError(
                        "HOP_ENDED",
                        f"{run.ended}: the hop run did not start ({err}); boards stopped",
                    ) from err
                raise
            code, lost = "HOP_ENDED", run.ended  # a STOP while it started
            if self._closing:
                code, lost = "STOPPING", "the console is stopping"
            elif lost is None and not runtime.control.is_operator(session.id):
                code, lost = "NOT_OPERATOR", "control changed while starting"
            if lost is not None:
                run.end(lost)
                try:
                    await self._stop_boards()
                finally:
                    await run.report()
                raise ConsoleError(code, f"{lost}: the hop run did not start; boards stopped")
        finally:
            self._pending = None
        self.run, self.owner, self.last_report = run, session.id, None
        runtime.broadcast({"type": "hop", "running": True, "started": True, **_empty()})
        return {
            "scenario": spec.scenario,
            "seconds": spec.seconds,
            "command": {
                "speed_mps": spec.command.speed_mps,
                "hop_height_m": spec.command.hop_height_m,
            },
            "mocap": f"{address[0]}:{address[1]}",
            "controller_pid": run.pid,
        }

    def _check_start(self) -> None:
        """Raise if the start was stopped or the console is stopping (before the child)."""
        if self._closing:
            raise ConsoleError("STOPPING", "the console is stopping: no hop run starts")
        if self._start_ended is not None:
            raise ConsoleError(
                "HOP_ENDED", f"{self._start_ended}: the hop run did not start; Start again"
            )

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

    def end(self, reason: str, boards: Iterable[str] = _BOARDS) -> None:
        """End the run; a STOP of ``boards`` took over. The panel STOPs the boards itself
        unless that STOP covered both."""
        if self._starting and self._start_ended is None:
            self._start_ended = reason  # before the child: ``_start`` looks after each step
        if self._pending is not None:
            self._pending.end(reason)  # still starting: it ends before or right after MOVE
        if self.run is not None and self.run.end(reason):
            self._hands_off = set(_BOARDS) <= set(boards)

    async def close(self) -> None:
        """The console stops: end a run still going; its controller STOPs the boards."""
        self._closing = True
        for run in (self.run, self._pending):
            if run is not None:
                await run.abandon("the console stopped")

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

    def _conclude(self, run: HopProcess) -> asyncio.Task[dict[str, Any]]:
        """The one task that finishes ``run`` (STOP unless hands off, then the report)."""
        if self._finishing is None:
            self._finishing = self._runtime.spawn(self._end_run(run), "hop end")
        return self._finishing

    async def _end_run(self, run: HopProcess) -> dict[str, Any]:
        stopped: list[str] = []
        stop_error = None
        if not self._hands_off:
            try:
                stopped = await self._stop_boards()
            except ConsoleError as err:
                stop_error = str(err)
        report = await run.report()
        self.run, self.owner, self.last_report = None, None, report
        self._finishing, self._hands_off = None, False
        runtime = self._runtime
        plot, energy = run.take_plot()
        runtime.broadcast({"type": "hop", "running": False, "plot": plot, "energy": energy})
        runtime.broadcast({"type": "hop_report", "reason": run.ended, "report": report})
        if run.stop_failed:
            # The controller's own STOP, at the end of its run (the console's is stop_error).
            failed = "; ".join(f"{b}: {why}" for b, why in run.stop_failed.items())
            runtime.broadcast(
                notice_message("error", f"hop run ended: the controller's STOP failed: {failed}")
            )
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


def _check_board(board: str, frame: TelemetryFrame, held_here: bool) -> None:
    """Refuse a board that is armed or has a latched fault other than Emerg. Stop."""
    if frame.telemetry.armed or held_here:
        # The controller must MOVE it, and a board refuses MOVE from a host that is not its
        # holder: it is not taken over behind the operator's back.
        held = "by this console (MOVE or the jog)" if held_here else "by another host"
        raise HopRunError(
            f"{board} is armed {held}: STOP it first "
            "(Start then clears the STOP, and the hop controller MOVEs it)"
        )
    other = frame.telemetry.faults & ~_STOP_BIT
    if other:
        raise HopRunError(
            f"{board} has latched faults {', '.join(fault_names(other))}: "
            "find the cause and clear them first"
        )


def _empty() -> dict[str, Any]:
    plot, energy = empty_columns()
    return {"plot": plot, "energy": energy}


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
    runtime.on_stop(panel.close)
    return panel


def refuse_while_hopping(runtime: ConsoleRuntime, boards: Iterable[str], action: str) -> None:
    """Raise HOP_RUNNING if a hop run moves any of ``boards``: a second source of setpoints
    would fight the controller, and quietly ending a run mid-flight drops the robot. The
    run's controller holds the boards, so the console could not take them over anyway (a
    board refuses MOVE and config from another host while armed); STOP ends the run."""
    flows = runtime.flows
    if flows is None or HOP_FLOW not in flows.graph:
        return
    panel = cast(HopPanel, flows.graph[HOP_FLOW].fn)
    moving = sorted(set(boards) & set(_BOARDS))
    if panel.busy and moving:
        raise ConsoleError(
            "HOP_RUNNING",
            f"{action} refused: a hop run moves {', '.join(moving)}; stop the hop run first",
        )


def end_hop(runtime: ConsoleRuntime, boards: Iterable[str], reason: str) -> None:
    """End a hop run if it moves any of ``boards`` (a STOP of them took over)."""
    flows, stopped = runtime.flows, list(boards)
    if flows is not None and HOP_FLOW in flows.graph and set(stopped) & set(_BOARDS):
        cast(HopPanel, flows.graph[HOP_FLOW].fn).end(reason, stopped)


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
