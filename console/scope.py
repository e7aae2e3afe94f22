"""The oscilloscope: every telemetry sample of the chosen channels, streamed in binary.

``/ws/scope`` (token and origin checked as ``/ws``) takes a JSON ``subscribe`` message
naming channels (``Bench.position``, ``Bench.joint_angle_rad``, ...) and then sends about
30 binary frames a second, each carrying per channel every sample since the previous frame
at the board's full telemetry rate. The byte layout is in docs/console.md ("Scope stream")
and in ``encode_frame``. ``/api/scope/channels`` lists the channels; ``/scope`` is the page.

Samples come straight from the board clients' receive path (``BoardClient.subscribe``): a
connection keeps the frames of its boards in a bounded buffer (oldest dropped and counted
when the browser falls behind) and reads the channel values when it packs a frame, so the
per-datagram cost is one append per connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any, Final

import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse

from console.auth import (
    TOKEN_HELP,
    WS_CLOSE_FORBIDDEN,
    WS_CLOSE_UNAUTHORIZED,
    presented_token,
    same_origin,
    token_ok,
)
from console.fields import TELEMETRY_FIELDS
from console.flows import DERIVED
from console.runtime import ConsoleRuntime
from drivers.client import TelemetryFrame

#: Version of the binary layout (in every frame's header).
SCOPE_VERSION: Final = 1
MAGIC: Final = b"JSCP"
#: magic, version, channel count, frame sequence number, subscription generation.
FRAME_HEADER: Final = struct.Struct("<4sHHII")
#: channel index, flags (0), sample count, samples dropped since the previous frame, 0.
CHANNEL_HEADER: Final = struct.Struct("<HHIII")
#: Binary frames per second (each carries every sample since the previous one).
FRAME_HZ: Final = 30.0
#: Frames per board kept for a browser that falls behind (4 s at 2 kHz) before dropping.
BACKLOG_FRAMES: Final = 8192
MAX_CHANNELS: Final = 64
MAX_TEXT: Final = 16 * 1024
#: Telemetry fields that are not signals (the time stamp is the time axis itself).
_NOT_CHANNELS: Final = frozenset({"board_time_us"})


class ScopeRequestError(Exception):
    """A refused scope request; ``channels`` names the unknown channels, if that is why."""

    def __init__(self, code: str, message: str, channels: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.code = code
        self.channels = channels


@dataclass(frozen=True, slots=True)
class ScopeChannel:
    """One signal the scope can show: a telemetry field or a derived flow of one board."""

    name: str
    """``<board>.<key>``."""
    board: str
    key: str
    label: str
    unit: str
    kind: str
    """``telemetry`` or ``derived``."""
    read: Callable[[TelemetryFrame], float] = field(compare=False, repr=False)

    def to_json(self) -> dict[str, str]:
        """What the page offers in its channel list."""
        return {
            "name": self.name,
            "board": self.board,
            "key": self.key,
            "label": self.label,
            "unit": self.unit,
            "kind": self.kind,
        }


def _telemetry_reader(key: str) -> Callable[[TelemetryFrame], float]:
    get = attrgetter(f"telemetry.{key}")
    return lambda frame: float(get(frame))


def channel_catalog(boards: Iterable[str]) -> dict[str, ScopeChannel]:
    """Every channel of ``boards``: telemetry fields, then the derived flows (console/flows.py).

    Derived channels evaluate the same functions as the graph's derived flows, on the same
    frames, so the scope sees every sample even though a flow holds only its latest value.
    """
    out: dict[str, ScopeChannel] = {}
    for board in boards:
        for f in TELEMETRY_FIELDS:
            if f.name not in _NOT_CHANNELS:
                ch = ScopeChannel(
                    f"{board}.{f.name}", board, f.name, f.label, f.unit, "telemetry",
                    _telemetry_reader(f.name),
                )  # fmt: skip
                out[ch.name] = ch
        for d in DERIVED:
            ch = ScopeChannel(f"{board}.{d.key}", board, d.key, d.label, d.unit, "derived", d.fn)
            out[ch.name] = ch
    return out


def parse_subscribe(raw: str | bytes, catalog: dict[str, ScopeChannel]) -> list[ScopeChannel]:
    """The channels a ``{"type": "subscribe", "channels": [...]}`` text asks for, or why not."""
    if isinstance(raw, bytes):
        raise ScopeRequestError("BAD_MESSAGE", "the scope takes JSON text messages, not binary")
    if len(raw) > MAX_TEXT:
        raise ScopeRequestError("BAD_MESSAGE", f"message longer than {MAX_TEXT} characters")
    try:
        msg = json.loads(raw)
    except ValueError as err:
        raise ScopeRequestError("BAD_MESSAGE", f"not JSON: {err}") from err
    if not isinstance(msg, dict) or msg.get("type") != "subscribe":
        raise ScopeRequestError("BAD_MESSAGE", 'expected {"type": "subscribe", "channels": [...]}')
    extra = set(msg) - {"type", "channels", "id"}
    if extra:
        raise ScopeRequestError("BAD_MESSAGE", f"unknown fields: {', '.join(sorted(extra))}")
    names = msg.get("channels")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ScopeRequestError("BAD_MESSAGE", "channels must be a list of channel names")
    if len(names) > MAX_CHANNELS:
        raise ScopeRequestError("BAD_MESSAGE", f"at most {MAX_CHANNELS} channels")
    if len(set(names)) != len(names):
        raise ScopeRequestError("BAD_MESSAGE", "a channel is named twice")
    unknown = tuple(n for n in names if n not in catalog)
    if unknown:
        raise ScopeRequestError(
            "UNKNOWN_CHANNEL", f"unknown channels: {', '.join(unknown)}", unknown
        )
    return [catalog[n] for n in names]


def encode_frame(
    seq: int,
    generation: int,
    blocks: list[tuple[int, np.ndarray, np.ndarray, int]],
) -> bytes:
    """One binary frame: header, then per channel (index, times [s], values, dropped).

    Every block starts on an 8-byte boundary so the page can view the times as a
    ``Float64Array`` without copying; a block with an odd sample count is padded by 4 zeros.
    """
    parts = [FRAME_HEADER.pack(MAGIC, SCOPE_VERSION, len(blocks), seq, generation)]
    for index, times, values, dropped in blocks:
        n = len(times)
        parts.append(CHANNEL_HEADER.pack(index, 0, n, dropped, 0))
        parts.append(np.asarray(times, dtype="<f8").tobytes())
        parts.append(np.asarray(values, dtype="<f4").tobytes())
        if n % 2:
            parts.append(b"\0\0\0\0")
    return b"".join(parts)


class ScopeConnection:
    """One scope browser: its channels and the frames waiting for its next binary frame."""

    def __init__(self, runtime: ConsoleRuntime, catalog: dict[str, ScopeChannel]) -> None:
        self._runtime = runtime
        self.catalog = catalog
        """The channels this connection may subscribe to."""
        self.channels: list[ScopeChannel] = []
        self.generation = 0
        self.seq = 0
        self.dropped_total = 0
        """Frames dropped (oldest first) because this browser fell behind."""
        self._frames: dict[str, deque[TelemetryFrame]] = {}
        self._dropped: dict[str, int] = {}
        self._unsubscribe: dict[str, Callable[[], None]] = {}

    def subscribe(self, channels: list[ScopeChannel]) -> dict[str, Any]:
        """Replace the channel set; boards no longer needed stop feeding this connection."""
        boards = {c.board for c in channels}
        for board in list(self._unsubscribe):
            if board not in boards:
                self._unsubscribe.pop(board)()
                self._frames.pop(board, None)
                self._dropped.pop(board, None)
        for board in boards - set(self._unsubscribe):
            frames: deque[TelemetryFrame] = deque(maxlen=BACKLOG_FRAMES)
            self._frames[board] = frames
            self._dropped[board] = 0
            self._unsubscribe[board] = self._runtime.hub.client(board).subscribe(
                self._collector(board, frames)
            )
        self.channels = channels
        self.generation += 1
        return {
            "type": "subscribed",
            "generation": self.generation,
            "channels": [{"index": i, **c.to_json()} for i, c in enumerate(channels)],
        }

    def _collector(
        self, board: str, frames: deque[TelemetryFrame]
    ) -> Callable[[TelemetryFrame], None]:
        def collect(frame: TelemetryFrame) -> None:
            if len(frames) == BACKLOG_FRAMES:
                self._dropped[board] += 1
                self.dropped_total += 1
            frames.append(frame)

        return collect

    def take_frame(self) -> bytes | None:
        """The samples since the last call as one binary frame (None with no channels)."""
        if not self.channels:
            return None
        batches: dict[str, list[TelemetryFrame]] = {}
        times: dict[str, np.ndarray] = {}
        dropped: dict[str, int] = {}
        for board, frames in self._frames.items():
            batch = list(frames)
            frames.clear()
            batches[board] = batch
            times[board] = np.fromiter(
                (f.board_time_us for f in batch), dtype=np.float64, count=len(batch)
            ) * 1e-6  # fmt: skip
            dropped[board], self._dropped[board] = self._dropped[board], 0
        blocks = []
        for index, ch in enumerate(self.channels):
            batch = batches[ch.board]
            values = np.fromiter((_safe(ch.read, f) for f in batch), np.float32, len(batch))
            blocks.append((index, times[ch.board], values, dropped[ch.board]))
        self.seq += 1
        return encode_frame(self.seq, self.generation, blocks)

    def close(self) -> None:
        """Stop collecting frames."""
        for unsubscribe in self._unsubscribe.values():
            unsubscribe()
        self._unsubscribe.clear()
        self._frames.clear()


def _safe(read: Callable[[TelemetryFrame], float], frame: TelemetryFrame) -> float:
    # A derived value that cannot be computed for one frame shows as a gap, not an error.
    try:
        return read(frame)
    except (ArithmeticError, ValueError):
        return float("nan")


def scope_router(runtime: ConsoleRuntime) -> APIRouter:
    """The scope's page, channel list and binary websocket (the app's token middleware
    guards the HTTP routes; the websocket checks the token itself)."""
    router = APIRouter()
    settings = runtime.settings

    def catalog() -> dict[str, ScopeChannel]:
        return channel_catalog(runtime.hub.names)

    @router.get("/scope")
    async def scope_page() -> FileResponse:
        """The oscilloscope page."""
        return FileResponse(
            settings.assets_dir / "scope.html", headers={"Cache-Control": "no-store"}
        )

    @router.get("/api/scope/channels")
    async def scope_channels() -> dict[str, Any]:
        """Every channel the scope can stream, and each board's telemetry rate."""
        rates: dict[str, float | None] = {}
        for name in runtime.hub.names:
            config = runtime.hub.client(name).config
            on = config is not None and config.enable_bcast
            rates[name] = 2000.0 / config.bcast_period if config is not None and on else None
        return {
            "version": SCOPE_VERSION,
            "frame_hz": FRAME_HZ,
            "boards": rates,
            "channels": [c.to_json() for c in catalog().values()],
        }

    @router.websocket("/ws/scope")
    async def scope_socket(ws: WebSocket) -> None:
        """Binary sample stream of the subscribed channels."""
        await ws.accept()
        if not token_ok(presented_token(ws.query_params, ws.cookies), settings.token):
            await ws.close(code=WS_CLOSE_UNAUTHORIZED, reason=TOKEN_HELP[:120])
            return
        if not same_origin(ws.headers.get("origin"), ws.headers.get("host")):
            await ws.close(code=WS_CLOSE_FORBIDDEN, reason="websocket from another origin")
            return
        await _serve_scope(ws, ScopeConnection(runtime, catalog()))

    return router


async def _serve_scope(ws: WebSocket, conn: ScopeConnection) -> None:
    """Read subscribe requests while one sender task sends replies and binary frames."""
    replies: asyncio.Queue[dict[str, Any]] = asyncio.Queue(64)
    replies.put_nowait({"type": "hello", "version": SCOPE_VERSION, "frame_hz": FRAME_HZ})

    async def send_loop() -> None:
        # The only task that writes to the socket, so replies and frames never interleave.
        loop = asyncio.get_running_loop()
        period = 1.0 / FRAME_HZ
        next_at = loop.time()
        while True:
            while not replies.empty():
                await ws.send_text(json.dumps(replies.get_nowait()))
            data = conn.take_frame()
            if data is not None:
                await ws.send_bytes(data)
            next_at = max(next_at + period, loop.time())
            with contextlib.suppress(TimeoutError):
                # A reply goes out at once; the frame clock keeps its own pace.
                reply = await asyncio.wait_for(replies.get(), next_at - loop.time())
                await ws.send_text(json.dumps(reply))

    sender = asyncio.get_running_loop().create_task(send_loop(), name="scope sender")
    try:
        while True:
            event = await ws.receive()
            if event["type"] == "websocket.disconnect":
                break
            raw = event.get("text")
            raw = raw if raw is not None else (event.get("bytes") or b"")
            rid = _request_id(raw)
            try:
                reply = conn.subscribe(parse_subscribe(raw, conn.catalog))
            except ScopeRequestError as err:
                reply = {
                    "type": "error",
                    "code": err.code,
                    "message": str(err),
                    "channels": list(err.channels),
                }
            if replies.full():
                break  # this browser sends requests faster than it reads: drop it
            replies.put_nowait({**reply, "id": rid})
    except (WebSocketDisconnect, RuntimeError):
        pass  # the browser went away mid-read
    finally:
        conn.close()
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender


def _request_id(raw: str | bytes) -> int | str | None:
    """The ``id`` of a request, echoed in its reply when it is a short string or integer."""
    if not isinstance(raw, str) or len(raw) > MAX_TEXT:
        return None
    try:
        msg = json.loads(raw)
    except ValueError:
        return None
    rid = msg.get("id") if isinstance(msg, dict) else None
    ok = (isinstance(rid, int) and not isinstance(rid, bool)) or (
        isinstance(rid, str) and len(rid) <= 64
    )
    return rid if ok else None
