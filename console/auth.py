"""The access token: random per start, required on every HTTP request and websocket.

The token arrives as the ``token`` query parameter (the URL ``jimi console`` prints) or as
the cookie the first visit sets, so the page's own requests need not carry it.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping
from typing import Final
from urllib.parse import urlsplit

from starlette.websockets import WebSocket

TOKEN_PARAM: Final = "token"
TOKEN_COOKIE: Final = "jimi_token"
#: What a refused request is told.
TOKEN_HELP: Final = (
    "missing or wrong access token: open the URL that `jimi console` printed "
    "(it ends in ?token=...)"
)
#: Websocket close code for a refused token (4000-4999 are for applications).
WS_CLOSE_UNAUTHORIZED: Final = 4401
#: Websocket close code for a socket opened by a page of another origin.
WS_CLOSE_FORBIDDEN: Final = 4403


def new_token() -> str:
    """A fresh random token (one per console start)."""
    return secrets.token_urlsafe(24)


def presented_token(query: Mapping[str, str], cookies: Mapping[str, str]) -> str | None:
    """The token a request carries, query parameter first."""
    return query.get(TOKEN_PARAM) or cookies.get(TOKEN_COOKIE)


def token_ok(presented: str | None, expected: str) -> bool:
    """True when ``presented`` is the token (compared in constant time)."""
    if not presented:
        return False
    return secrets.compare_digest(presented.encode(), expected.encode())


def same_origin(origin: str | None, host: str | None) -> bool:
    """False when a browser page of another site opened a websocket (no Origin: not a page)."""
    return origin is None or urlsplit(origin).netloc == host


async def admit_websocket(ws: WebSocket, token: str) -> bool:
    """True when an accepted websocket carries ``token`` and comes from a page of this
    origin; otherwise it is closed with the reason (4401 or 4403) and False returned.

    The one check of every websocket route (``/ws``, ``/ws/scope``, the twin's ``/twin``).
    The socket must be accepted first: a refused handshake carries no reason to the browser.
    """
    if not token_ok(presented_token(ws.query_params, ws.cookies), token):
        await ws.close(code=WS_CLOSE_UNAUTHORIZED, reason=TOKEN_HELP[:120])
        return False
    if not same_origin(ws.headers.get("origin"), ws.headers.get("host")):
        await ws.close(code=WS_CLOSE_FORBIDDEN, reason="websocket from another origin")
        return False
    return True
