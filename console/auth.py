"""The access token: random per start, required on every HTTP request and websocket.

The token arrives as the ``token`` query parameter (the URL ``jimi console`` prints) or as
the cookie the first visit sets, so the page's own requests need not carry it.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping
from typing import Final
from urllib.parse import urlsplit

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
