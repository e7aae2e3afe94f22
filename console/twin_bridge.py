"""The twin behind the console's origin and token: viser's page and websocket, relayed.

viser listens on 127.0.0.1 only; browsers reach it through the console:

- ``GET /twin/`` (and ``/twin/<file>``): viser's client files, fetched from viser's own HTTP
  server (the token middleware guards them like every page); its HTML page gets the
  console's emergency STOP (``STOP_SCRIPT``: the button, Space and Esc, as on every page);
- websocket ``/twin``: viser's client opens ``ws://<page host>/twin`` (it builds the URL from
  the page's, query dropped, so the token comes from the cookie the first visit set). The
  route checks token and Origin as ``/ws`` does, opens viser's socket with the same
  subprotocol (viser checks its version there) and relays frames both ways until either
  side closes;
- ``GET /api/twin``: what the scene shows, read back from viser's scene handles (server
  side), with the twin's counters.

``TwinService`` starts the twin when the console's boards include JIMI's Knee and Hip.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any, Final

import httpx
import websockets
from fastapi import APIRouter, Response, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, RedirectResponse
from websockets.asyncio.client import ClientConnection

from backend.robot import Mount
from console.auth import admit_websocket
from console.errors import ConsoleError
from console.runtime import ConsoleRuntime
from console.twin import Twin, TwinOptions
from console.twin_body import MocapBody
from console.twin_pose import HIP_BOARD, KNEE_BOARD, TwinState
from drivers.client import BoardClient, TelemetryFrame

_log = logging.getLogger(__name__)

#: Websocket close code when this console has no twin (boards other than Knee and Hip).
WS_CLOSE_NO_TWIN: Final = 4404
#: Largest viser message relayed (viser's own limit).
MAX_MESSAGE: Final = 50 * 1024 * 1024
#: Headers of viser's HTTP answers passed on to the browser.
_PASSED_HEADERS: Final = ("content-type",)
#: Added to viser's page before ``</body>``: the STOP button and keys of web_assets/stop.js.
STOP_SCRIPT: Final = b'<script type="module" src="/static/stop_page.js"></script>'
NO_TWIN: Final = (
    f"no 3D twin: it needs JIMI's {KNEE_BOARD} and {HIP_BOARD} boards "
    "(e.g. jimi console --scenario stand)"
)


def _named(client: BoardClient) -> TelemetryFrame | None:
    """``client``'s latest frame, None while it carries the board's address: frames read
    before the board said its name (the first at start-up) are not the Knee's or the Hip's."""
    frame = client.latest
    return frame if frame is not None and frame.board == client.name else None


class TwinService:
    """Starts and stops the twin with the console (when the boards are JIMI's)."""

    def __init__(self, runtime: ConsoleRuntime) -> None:
        self.runtime = runtime
        self.twin: Twin | None = None
        self.body: MocapBody | None = None
        """The twin's motion capture (``ConsoleSettings.twin_mocap``), when it has one."""

    def start(self) -> None:
        """Start the twin if the hub has a Knee and a Hip board."""
        hub = self.runtime.hub
        if not {KNEE_BOARD, HIP_BOARD} <= set(hub.names):
            return
        text = self.runtime.settings.twin_mount
        try:
            mount = Mount(text)
        except ValueError:
            allowed = ", ".join(m.value for m in Mount)
            raise ConsoleError("BAD_SETTING", f"twin_mount {text!r}: allowed {allowed}") from None
        knee, hip = hub.client(KNEE_BOARD), hub.client(HIP_BOARD)
        address = self.runtime.settings.twin_mocap
        if address is not None and mount is not Mount.STAND:
            self.body = MocapBody(address)
            self.body.start()
        body = self.body.latest if self.body is not None else None
        try:
            self.twin = Twin(lambda: (_named(knee), _named(hip)), TwinOptions(mount=mount), body)
            self.twin.start()
        except BaseException:
            self.stop()  # the motion-capture listener must not outlive a twin that never ran
            raise

    def stop(self) -> None:
        """Stop the twin (if it runs) and its motion capture."""
        if self.twin is not None:
            self.twin.stop()
            self.twin = None
        if self.body is not None:
            self.body.stop()
            self.body = None


def twin_json(twin: Twin, body: MocapBody | None = None) -> dict[str, Any]:
    """What the scene shows, read from viser's handles, and the twin's counters (with its
    motion capture's, ``body``, when it has one)."""
    state, links = twin.snapshot()
    return {
        "mocap": None if body is None else {"address": list(body.address), **body.counters()},
        "mount": twin.options.mount.value,
        "viser_port": twin.port,
        "updates": twin.updates,
        "errors": twin.errors,
        "viewers": twin.viewers,
        "links": links,
        **({} if state is None else state_json(state)),
    }


def state_json(state: TwinState) -> dict[str, Any]:
    """A ``TwinState`` as JSON (angles in rad, positions in m, forces in N)."""
    return {
        "board_time_us": state.board_time_us,
        "measured": {"hip_rad": state.measured.hip_rad, "knee_rad": state.measured.knee_rad},
        "commanded": {"hip_rad": state.commanded.hip_rad, "knee_rad": state.commanded.knee_rad},
        "world_p_foot_m": state.world_p_foot.tolist(),
        "world_p_com_m": state.world_p_com.tolist(),
        "world_f_grf_n": state.world_f_grf.tolist(),
        "body": {
            "x_m": state.body.x_m,
            "z_m": state.body.z_m,
            "pitch_rad": state.body.pitch_rad,
            "source": state.body_source,
        },
    }


def twin_router(service: TwinService) -> APIRouter:
    """``/twin/``, the ``/twin`` websocket and ``/api/twin``."""
    router = APIRouter()
    token = service.runtime.settings.token

    @router.get("/api/twin")
    async def api_twin() -> Response:
        """The twin's scene state (404 when this console has none)."""
        twin = service.twin
        if twin is None:
            return _no_twin()
        try:
            # Off the loop: the read brings the scene to the newest frames first (about
            # 0.5 ms, and a wait while the twin's thread moves it).
            return JSONResponse(await asyncio.to_thread(twin_json, twin, service.body))
        except ConsoleError as err:  # TWIN_STOPPED: the console is stopping
            return JSONResponse({"error": err.to_json()}, status_code=503)

    @router.get("/twin")
    async def twin_slash() -> RedirectResponse:
        """viser's client resolves its websocket from the page URL: serve it at ``/twin/``."""
        return RedirectResponse("/twin/")

    @router.get("/twin/{path:path}")
    async def twin_files(path: str) -> Response:
        """viser's client files, as viser serves them."""
        if service.twin is None:
            return _no_twin()
        # Identity: the bytes are relayed as they come (loopback, no need to compress).
        headers = {"accept-encoding": "identity"}
        url = f"http://127.0.0.1:{service.twin.port}/{path}"
        async with httpx.AsyncClient(timeout=5.0, trust_env=False) as client:
            try:
                upstream = await client.get(url, headers=headers)
            except httpx.HTTPError as err:
                message = f"the twin's viser server did not answer: {err}"
                return JSONResponse(
                    {"error": {"code": "TWIN_UNREACHABLE", "message": message, "field": None}},
                    status_code=502,
                )
        passed = {k: v for k, v in upstream.headers.items() if k.lower() in _PASSED_HEADERS}
        # The page changes with viser's version: never cached across console restarts.
        passed["cache-control"] = "no-store"
        content = upstream.content
        if passed.get("content-type", "").startswith("text/html"):
            content = with_stop(content)
        return Response(content, status_code=upstream.status_code, headers=passed)

    @router.websocket("/twin")
    async def twin_socket(ws: WebSocket) -> None:
        """Relay between the browser and viser's websocket."""
        offered: list[str] = list(ws.scope.get("subprotocols", []))
        viser_protocols = [p for p in offered if p.startswith("viser-v")]
        await ws.accept(subprotocol=viser_protocols[0] if viser_protocols else None)
        if not await admit_websocket(ws, token):
            return
        twin = service.twin
        if twin is None:
            await ws.close(code=WS_CLOSE_NO_TWIN, reason=NO_TWIN[:120])
            return
        try:
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{twin.port}",
                subprotocols=[websockets.Subprotocol(p) for p in viser_protocols] or None,
                max_size=MAX_MESSAGE,
                compression=None,
                proxy=None,
                open_timeout=5.0,
            )
        except (OSError, websockets.WebSocketException, TimeoutError) as err:
            _log.warning("twin relay: viser refused: %s", err)
            await ws.close(code=1011, reason="the twin's viser server did not answer")
            return
        await _relay(ws, upstream)

    return router


def with_stop(page: bytes) -> bytes:
    """viser's HTML page with the console's STOP script before its last ``</body>``."""
    at = page.rfind(b"</body>")
    if at < 0:
        return page + STOP_SCRIPT
    return page[:at] + STOP_SCRIPT + page[at:]


def _no_twin() -> JSONResponse:
    return JSONResponse(
        {"error": {"code": "NO_TWIN", "message": NO_TWIN, "field": None}}, status_code=404
    )


async def _relay(ws: WebSocket, upstream: ClientConnection) -> None:
    """Frames both ways until one side closes; then close the other."""

    async def to_viser() -> None:
        while True:
            event = await ws.receive()
            if event["type"] == "websocket.disconnect":
                return
            data = event.get("bytes")
            await upstream.send(data if data is not None else event.get("text") or "")

    async def to_browser() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    loop = asyncio.get_running_loop()
    tasks = [loop.create_task(to_viser()), loop.create_task(to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(
                asyncio.CancelledError, WebSocketDisconnect, RuntimeError, Exception
            ):
                await task
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close()
