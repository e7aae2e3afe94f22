"""A program on the console's websocket as a page is: requests with ids and their replies,
binary telemetry frames decoded and acknowledged as the page acknowledges them.

The soak's scripted operators (console/soak.py), the hop-panel benchmark and the tests that
drive a console as an operator talk to it through this one client, so they speak the
protocol of docs/console-api.md the same way (the tests and the benchmark of the binary
frames themselves read them raw). Every wait is bounded.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

from websockets.sync.client import ClientConnection, connect

from console.errors import ConsoleError
from console.telemetry_wire import Frame, ack_bytes, decode_frame

#: A predicate on one JSON message (a decoded binary frame's message included).
Match = Callable[[dict[str, Any]], bool]


def ws_url(page: str, telemetry: bool = True) -> str:
    """The websocket URL of the console whose page is at ``page`` (``http://HOST:PORT/?token=
    ...``, as ``jimi console`` prints it); ``telemetry=False`` asks for replies and pushed
    JSON only, without the binary telemetry frames."""
    host_port, sep, token = page.partition("/?token=")
    if not sep or not host_port.startswith("http://"):
        raise ConsoleError(
            "BAD_URL", f"expected the console's page as http://HOST:PORT/?token=..., got {page!r}"
        )
    url = f"ws://{host_port.removeprefix('http://')}/ws?token={token}"
    return url if telemetry else f"{url}&telemetry=off"


class PageClient:
    """One websocket to the console, used as a page uses it (``close`` when done)."""

    def __init__(self, url: str, open_timeout: float = 10.0, retry_refused_s: float = 0.0):
        """Connect to ``url`` (``ws_url``); a refused connection is tried again for up to
        ``retry_refused_s`` (a console prints its URL just before it listens)."""
        deadline = time.monotonic() + retry_refused_s
        while True:
            try:
                self.ws: ClientConnection = connect(url, proxy=None, open_timeout=open_timeout)
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self._next_id = 0
        self.layouts: dict[str, dict[str, Any]] = {}
        """The latest ``layout`` message of each binary frame kind."""
        self.last_frame: Frame | None = None
        """The header and message of the last binary frame read."""

    def close(self) -> None:
        """Close the socket (the console sees the page leave)."""
        self.ws.close()

    def send_raw(self, data: str | bytes) -> None:
        """Send a frame as is."""
        self.ws.send(data)

    def receive(self, timeout: float) -> dict[str, Any]:
        """The next message (``TimeoutError`` if none comes in ``timeout`` s); a binary frame
        is decoded as the page does and acknowledged, else the console holds back the next."""
        data = self.ws.recv(timeout=timeout)
        if isinstance(data, bytes):
            frame = decode_frame(data, self.layouts)
            self.ws.send(ack_bytes(frame.seq))
            self.last_frame = frame
            return frame.message
        msg: dict[str, Any] = json.loads(data)
        if msg.get("type") == "layout":
            self.layouts[msg["kind"]] = msg
        return msg

    def wait(
        self, predicate: Match, timeout: float = 3.0, what: str = "matching message"
    ) -> dict[str, Any]:
        """The next message matching ``predicate`` (others are read and skipped);
        ``ConsoleError`` ``NO_MESSAGE`` naming ``what`` if none comes in ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = self.receive(left)
            except TimeoutError:
                break
            if predicate(msg):
                return msg
        raise ConsoleError("NO_MESSAGE", f"no {what} from the console in {timeout:g} s")

    def drain(self) -> None:
        """Read (and acknowledge) everything already queued."""
        while True:
            try:
                self.receive(0)
            except TimeoutError:
                return

    def send_request(self, kind: str, **fields: Any) -> int:
        """Send a request without waiting; its id."""
        self._next_id += 1
        self.ws.send(json.dumps({"type": kind, "id": self._next_id, **fields}))
        return self._next_id

    def request(self, kind: str, timeout: float = 3.0, **fields: Any) -> dict[str, Any]:
        """Send a request and return its reply, refused or not (``ConsoleError``
        ``NO_MESSAGE`` if none comes in ``timeout`` s)."""
        rid = self.send_request(kind, **fields)
        return self.wait(
            lambda m: m.get("type") == "reply" and m.get("id") == rid,
            timeout,
            f"reply to {kind!r} (id {rid})",
        )
