"""The FastAPI app: the page, a small HTTP API, and the websocket (``create_app``).

HTTP (all need the token): ``/`` the page, ``/static/*`` its files, ``/docs`` this API's
OpenAPI documentation (Swagger UI served from ``/static/vendor``: no CDN, works offline),
``/api/schema`` field labels and limits, ``/api/boards`` boards with config and latest
frame, ``/api/boards/{name}``, ``/api/flows`` flow statistics, ``/api/browsers`` what each
browser was sent and skipped, ``POST /api/config/check``
parses an uploaded config file. Everything that acts on a board goes through the websocket
``/ws`` (console/messages.py), where the operator seat is known.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from fastapi import FastAPI, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from console.auth import (
    TOKEN_COOKIE,
    TOKEN_HELP,
    TOKEN_PARAM,
    admit_websocket,
    presented_token,
    token_ok,
)
from console.config_json import config_to_json, parse_config_file
from console.errors import ConsoleError
from console.fields import schema_json
from console.flows import derived_schema
from console.handlers import handle
from console.hop_panel import hop_router
from console.messages import (
    SCHEMA_VERSION,
    ClientMessage,
    control_message,
    error_message,
    notice_message,
    parse_client_message,
    reply_message,
    request_id_of,
)
from console.observer import observer_schema
from console.runtime import ConsoleRuntime, ConsoleSettings, Session
from console.scope import scope_router
from console.telemetry_wire import parse_ack
from console.twin_bridge import TwinService, twin_router

_log = logging.getLogger(__name__)
#: Where the vendored Swagger UI is served (web_assets/vendor/swagger-ui/README.md).
_SWAGGER = "/static/vendor/swagger-ui"


def create_app(settings: ConsoleSettings) -> FastAPI:
    """A console app for ``settings``; its lifespan starts and stops the boards' runtime."""
    runtime = ConsoleRuntime(settings)
    twin = TwinService(runtime)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await runtime.start()
        try:
            twin.start()
            yield
        finally:
            twin.stop()
            await runtime.stop()

    app = FastAPI(title="JIMI console", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.state.runtime = runtime
    app.state.twin = twin

    @app.middleware("http")
    async def require_token(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        """Refuse any request without the token; remember a good one in a cookie."""
        presented = presented_token(request.query_params, request.cookies)
        if not token_ok(presented, settings.token):
            return JSONResponse(
                {"error": {"code": "UNAUTHORIZED", "message": TOKEN_HELP, "field": None}},
                status_code=401,
            )
        response = await call_next(request)
        if request.query_params.get(TOKEN_PARAM):
            # First visit by the printed URL: later requests (and the websocket) use the cookie.
            response.set_cookie(TOKEN_COOKIE, settings.token, httponly=True, samesite="strict")
        return response

    @app.get("/")
    async def index() -> FileResponse:
        """The page."""
        return FileResponse(
            settings.assets_dir / "index.html", headers={"Cache-Control": "no-store"}
        )

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        """Swagger UI on /openapi.json, from the vendored copy (the console runs offline)."""
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="JIMI console: HTTP API",
            swagger_js_url=f"{_SWAGGER}/swagger-ui-bundle.js",
            swagger_css_url=f"{_SWAGGER}/swagger-ui.css",
            swagger_favicon_url="data:,",  # the default icon is fetched from the internet
        )

    app.mount("/static", StaticFiles(directory=settings.assets_dir), name="static")
    app.include_router(scope_router(runtime))  # /scope, /api/scope/channels, /ws/scope
    app.include_router(twin_router(twin))  # /twin/, /twin (websocket), /api/twin
    app.include_router(hop_router(runtime))  # /api/hop (start and stop: the websocket)

    @app.get("/api/schema")
    async def api_schema() -> dict[str, Any]:
        """Labels, units and limits the page builds its forms from."""
        return {
            **schema_json(),
            "derived": derived_schema(),
            "observer": observer_schema(),
            "ws_schema_version": SCHEMA_VERSION,
            "description": settings.description,
        }

    @app.get("/api/boards")
    async def api_boards() -> dict[str, Any]:
        """Every board with its held config, latest frame and counters."""
        hub = runtime.hub
        return {
            "boards": [
                {**hub.describe(n), "frame": hub.frame_json(n), "counters": hub.counters_json(n)}
                for n in hub.names
            ],
            "operator": runtime.control.operator,
        }

    @app.get("/api/boards/{name}")
    async def api_board(name: str, fresh: bool = False) -> Response:
        """One board; ``fresh`` asks the board for its config first."""
        hub = runtime.hub
        try:
            if fresh:
                await hub.request_config(name)
            body = {**hub.describe(name), "frame": hub.frame_json(name)}
        except ConsoleError as err:
            return _error_response(err)
        return JSONResponse(body)

    @app.get("/api/browsers")
    async def api_browsers() -> dict[str, Any]:
        """Every browser on ``/ws``: binary frames sent and skipped (latest wins) per kind,
        frames in flight and waiting, JSON messages queued."""
        operator = runtime.control.operator
        return {"browsers": [s.to_json(operator) for s in runtime.sessions.values()]}

    @app.get("/api/flows")
    async def api_flows() -> dict[str, Any]:
        """Statistics of every dataflow flow."""
        assert runtime.flows is not None
        return {"flows": runtime.flows.flows_json()}

    @app.post("/api/config/check")
    async def api_config_check(request: Request) -> Response:
        """Parse an uploaded config file; 400 with the field at fault when it is bad."""
        try:
            config = parse_config_file(await request.body())
        except ConsoleError as err:
            return _error_response(err)
        return JSONResponse({"config": config_to_json(config)})

    @app.websocket("/ws")
    async def websocket(ws: WebSocket) -> None:
        """The live channel: telemetry out, requests in (console/messages.py)."""
        await ws.accept()
        if not await admit_websocket(ws, settings.token):
            return
        await _serve_socket(runtime, ws)

    return app


def _error_response(err: ConsoleError) -> JSONResponse:
    status = 404 if err.code == "UNKNOWN_BOARD" else 400
    return JSONResponse({"error": err.to_json()}, status_code=status)


async def _serve_socket(runtime: ConsoleRuntime, ws: WebSocket) -> None:
    """One browser: a sender task drains its outbox while this loop reads requests."""
    peer = f"{ws.client.host}:{ws.client.port}" if ws.client else ""
    # ``telemetry=off``: a page that only sends requests (the STOP of the scope and twin).
    session = runtime.open_session(peer, telemetry=ws.query_params.get("telemetry") != "off")
    hub = runtime.hub
    session.offer(
        {
            "type": "welcome",
            "session": session.id,
            "schema_version": SCHEMA_VERSION,
            "boards": [hub.describe(n) for n in hub.names],
        }
    )
    session.offer(control_message(runtime.control.operator, session.id))
    for text in runtime.state_notices:
        session.offer(notice_message("warning", text))

    async def send_loop() -> None:
        # The only task writing to the socket: JSON messages, then the newest frames.
        while not session.closed:
            session.wake.clear()
            item = session.next_to_send()
            if item is None:
                await session.wake.wait()
            elif isinstance(item, bytes):
                await ws.send_bytes(item)
            else:
                await ws.send_text(item)
        # The outbox overflowed: this browser stopped reading; let it reconnect afresh.
        await ws.close(code=1013, reason="browser too slow to read; reconnect")

    sender = asyncio.get_running_loop().create_task(send_loop(), name=f"send {session.id}")
    try:
        while not session.closed:
            event = await ws.receive()
            if event["type"] == "websocket.disconnect":
                break
            raw = event.get("text")
            if raw is None:
                _acknowledge(session, event.get("bytes") or b"")
                continue
            _dispatch(runtime, session, raw)
    except (WebSocketDisconnect, RuntimeError):
        pass  # the browser went away mid-read
    finally:
        runtime.close_session(session)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender


def _acknowledge(session: Session, data: bytes) -> None:
    """A binary message is the page's ack of a frame; anything else is refused, as text."""
    try:
        session.ack(parse_ack(data))
    except ConsoleError as err:
        session.offer(error_message(None, None, err))


def _dispatch(runtime: ConsoleRuntime, session: Session, raw: str | bytes) -> None:
    """Parse one message and run it in its own task (a slow config write never delays STOP)."""
    try:
        msg = parse_client_message(raw)
    except ConsoleError as err:
        session.offer(error_message(None, request_id_of(raw), err))
        return
    runtime.spawn(_run(runtime, session, msg), f"{session.id} {type(msg).__name__}")


async def _run(runtime: ConsoleRuntime, session: Session, msg: ClientMessage) -> None:
    """Handle one request and queue its reply; no error escapes into the loop."""
    rid = msg.id
    audit = runtime.audit
    try:
        result = await handle(runtime, session, msg)
    except ConsoleError as err:
        audit.record(session.id, session.client, msg, "refused", err)
        session.offer(error_message(msg, rid, err))
    except Exception as err:  # a bug in one handler must not end the connection
        _log.exception("handler for %s failed", type(msg).__name__)
        internal = ConsoleError("INTERNAL", f"internal error: {err}")
        audit.record(session.id, session.client, msg, "failed", internal)
        session.offer(error_message(msg, rid, internal))
    else:
        audit.record(session.id, session.client, msg, "accepted")
        session.offer(reply_message(msg, rid, result))
