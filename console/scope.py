"""The oscilloscope: every telemetry sample of the chosen channels, streamed in binary.

``/ws/scope`` (token and origin checked as ``/ws``) takes a JSON ``subscribe`` message
naming channels (``Bench.position``, ``Bench.joint_angle_rad``, ...) and then sends about
60 binary frames a second, each carrying per channel every sample since the previous frame
at the board's full telemetry rate. The byte layout is in docs/console.md ("Scope stream")
and in ``encode_frame``. ``/api/scope/channels`` lists the channels; ``/scope`` is the page.

Samples come straight from the board clients' receive path (``BoardClient.subscribe``): a
connection keeps the frames of its boards in a bounded buffer (oldest dropped and counted
when the browser falls behind) and reads the channel values when it packs a frame, so the
per-datagram cost is one append per connection. Observer estimates and power terms come
from the graph's ``<board>.observer`` flow, and run-time derived channels from their
``calc.<name>`` flows, the same way: one append per value (console/scope_flows.py).
``/api/scope/derived`` adds (POST) and removes (DELETE) derived channels.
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
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse

from backend.dataflow import fields_getter
from console.auth import admit_websocket
from console.fields import TELEMETRY_FIELDS
from console.flows import DERIVED, ConsoleFlows
from console.runtime import ConsoleRuntime
from console.scope_flows import (
    CALC,
    CalcSpec,
    ScopeChannelError,
    add_calc,
    calc_specs,
    graph_labels,
    remove_calc,
    sample_power,
)
from console.scope_gaps import LastSample, find_gaps
from drivers.client import TelemetryFrame

#: Version of the binary layout (in every frame's header).
SCOPE_VERSION: Final = 1
MAGIC: Final = b"JSCP"
#: magic, version, channel count, frame sequence number, subscription generation.
FRAME_HEADER: Final = struct.Struct("<4sHHII")
#: channel index, flags (0), sample count, samples dropped since the previous frame, 0.
CHANNEL_HEADER: Final = struct.Struct("<HHIII")
#: Binary frames per second (each carries every sample since the previous one): as often
#: as a display refreshes, so every drawn frame of the page has new samples.
FRAME_HZ: Final = 60.0
#: Frames per board kept for a browser that falls behind (4 s at 2 kHz) before dropping.
BACKLOG_FRAMES: Final = 8192
MAX_CHANNELS: Final = 64
MAX_TEXT: Final = 16 * 1024
#: Telemetry fields that are not signals (the time stamp is the time axis itself).
_NOT_CHANNELS: Final = frozenset({"board_time_us"})


#: A refused scope request (one of the console's errors).
ScopeRequestError = ScopeChannelError


@dataclass(frozen=True, slots=True)
class ScopeChannel:
    """One signal the scope can show, of one board (or ``calc``, a run-time channel)."""

    name: str
    """``<board>.<key>``."""
    board: str
    key: str
    label: str
    unit: str
    kind: str
    """``telemetry``, ``derived`` (console/flows.py), ``observer``, ``power`` or ``calc``."""
    read: Callable[[Any], float] = field(compare=False, repr=False)
    """Reads the value from an item of the channel's stream (see ``stream``)."""

    @property
    def stream(self) -> tuple[str, str]:
        """Which stream feeds it: board frames, a board's estimates, or a calc flow."""
        if self.kind in ("telemetry", "derived"):
            return ("frames", self.board)
        if self.kind in ("observer", "power"):
            return ("estimates", self.board)
        return ("calc", self.key)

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


@dataclass(frozen=True, slots=True)
class _EstimateSample:
    """An estimate as a scope stream keeps it: board time, value, and the belief behind it."""

    time_s: float
    seq: int
    """Sequence number of the frame the estimate was made from."""
    estimate: Any
    params: Any


def _telemetry_reader(key: str) -> Callable[[TelemetryFrame], float]:
    get = attrgetter(f"telemetry.{key}")
    return lambda frame: float(get(frame))


def _estimate_reader(name: str) -> Callable[[_EstimateSample], float]:
    return lambda s: float(getattr(s.estimate, name))


def _power_reader(name: str) -> Callable[[_EstimateSample], float]:
    return lambda s: sample_power(s.estimate, s.params, name)


def channel_catalog(
    boards: Iterable[str], calcs: Iterable[CalcSpec] = ()
) -> dict[str, ScopeChannel]:
    """Every channel of ``boards``: telemetry fields, the derived flows (console/flows.py),
    the observer's estimates and power terms, then the run-time ``calcs``.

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
        for g in graph_labels():
            reader = _estimate_reader(g.field) if g.kind == "observer" else _power_reader(g.field)
            ch = ScopeChannel(f"{board}.{g.key}", board, g.key, g.label, g.unit, g.kind, reader)
            out[ch.name] = ch
    for spec in calcs:
        ch = ScopeChannel(
            f"{CALC}.{spec.name}", CALC, spec.name, spec.label, spec.unit, "calc",
            lambda item: float(item[1]),
        )  # fmt: skip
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
    """One scope browser: its channels and the values waiting for its next binary frame."""

    def __init__(
        self,
        runtime: ConsoleRuntime,
        catalog: dict[str, ScopeChannel] | Callable[[], dict[str, ScopeChannel]],
    ) -> None:
        self._runtime = runtime
        self._catalog = catalog
        self.channels: list[ScopeChannel] = []
        self.generation = 0
        self.seq = 0
        self.dropped_total = 0
        """Values dropped (oldest first) because this browser fell behind."""
        self._items: dict[tuple[str, str], deque[Any]] = {}
        self._dropped: dict[tuple[str, str], int] = {}
        self._unsubscribe: dict[tuple[str, str], Callable[[], None]] = {}
        self._fields: dict[str, tuple[list[str], Callable[[Any], tuple[Any, ...]]]] = {}
        """Per board, the telemetry fields subscribed and a reader of all of them at once."""
        self._last: dict[tuple[str, str], LastSample] = {}
        """Per stream, the last item sent (where the next batch's gaps are counted from)."""

    @property
    def catalog(self) -> dict[str, ScopeChannel]:
        """The channels this connection may subscribe to now."""
        return self._catalog() if callable(self._catalog) else self._catalog

    def subscribe(self, channels: list[ScopeChannel]) -> dict[str, Any]:
        """Replace the channel set; streams no longer needed stop feeding this connection."""
        streams = {c.stream for c in channels}
        for key in list(self._unsubscribe):
            if key not in streams:
                self._unsubscribe.pop(key)()
                self._items.pop(key, None)
                self._dropped.pop(key, None)
                self._last.pop(key, None)
        for key in streams - set(self._unsubscribe):
            items: deque[Any] = deque(maxlen=BACKLOG_FRAMES)
            self._items[key] = items
            self._dropped[key] = 0
            self._unsubscribe[key] = self._open(key, self._collector(key, items))
        self.channels = channels
        by_board: dict[str, list[str]] = {}
        for c in channels:
            if c.kind == "telemetry":
                by_board.setdefault(c.board, []).append(c.key)
        self._fields = {board: (names, fields_getter(names)) for board, names in by_board.items()}
        self.generation += 1
        return {
            "type": "subscribed",
            "generation": self.generation,
            "channels": [{"index": i, **c.to_json()} for i, c in enumerate(channels)],
        }

    def _open(self, key: tuple[str, str], collect: Callable[[Any], None]) -> Callable[[], None]:
        """Start feeding ``collect`` from stream ``key``; returns how to stop."""
        what, name = key
        if what == "frames":
            return self._runtime.hub.client(name).subscribe(collect)
        flows = _flows(self._runtime)
        if what == "estimates":
            source, params = flows.sources[name], flows.observer_params[name]

            def estimate(value: Any) -> None:
                # Inline flow: the source still holds the frame this estimate was made from.
                frame = source.value
                collect(_EstimateSample(frame.board_time_us * 1e-6, frame.seq, value, params.value))

            return flows.graph.subscribe(flows.estimates[name], estimate).close
        return flows.graph.subscribe(f"{CALC}.{name}", collect).close

    def _collector(self, key: tuple[str, str], items: deque[Any]) -> Callable[[Any], None]:
        def collect(item: Any) -> None:
            if len(items) == BACKLOG_FRAMES:
                self._dropped[key] += 1
                self.dropped_total += 1
            items.append(item)

        return collect

    def take_frame(self) -> bytes | None:
        """The samples since the last call as one binary frame (None with no channels).

        Where frames of a board went missing, every channel of its streams gets a NaN
        sample (console/scope_gaps.py): the page does not join its trace across it.
        """
        if not self.channels:
            return None
        batches: dict[tuple[str, str], list[Any]] = {}
        times: dict[tuple[str, str], np.ndarray] = {}
        gaps: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        dropped: dict[tuple[str, str], int] = {}
        for key, items in self._items.items():
            batch = list(items)
            items.clear()
            batches[key] = batch
            times[key] = np.fromiter(map(_time_of(key[0]), batch), np.float64, len(batch))
            gaps[key] = self._gaps(key, batch, times[key])
            dropped[key], self._dropped[key] = self._dropped[key], 0
        # Telemetry fields of a board are read together, one call per frame, not per value.
        fields: dict[str, np.ndarray] = {}
        for board, (names, get) in self._fields.items():
            batch = batches[("frames", board)]
            rows = [get(frame.telemetry) for frame in batch]
            table = np.array(rows, np.float64).reshape(len(batch), len(names))
            fields.update({f"{board}.{n}": table[:, i] for i, n in enumerate(names)})
        blocks = []
        for index, ch in enumerate(self.channels):
            batch = batches[ch.stream]
            if ch.name in fields:
                values = fields[ch.name].astype(np.float32)
            else:
                values = np.fromiter((_safe(ch.read, f) for f in batch), np.float32, len(batch))
            at, marks = gaps[ch.stream]
            t = times[ch.stream]
            if len(at):
                t, values = np.insert(t, at, marks), np.insert(values, at, np.float32("nan"))
            blocks.append((index, t, values, dropped[ch.stream]))
        self.seq += 1
        return encode_frame(self.seq, self.generation, blocks)

    def _gaps(
        self, key: tuple[str, str], batch: list[Any], times_s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where frames of the stream's board are missing before items of ``batch``."""
        what, board = key
        if what == "calc" or not batch:  # calc items carry no sequence number
            return np.zeros(0, np.intp), np.zeros(0, np.float64)
        seqs = np.fromiter((item.seq for item in batch), np.int64, len(batch))
        config = getattr(self._runtime.hub.client(board), "config", None)
        period_s = config.bcast_period * 0.5e-3 if config is not None else None
        found = find_gaps(seqs, times_s, self._last.get(key), period_s)
        self._last[key] = LastSample(int(seqs[-1]), float(times_s[-1]))
        return found

    def close(self) -> None:
        """Stop collecting."""
        for unsubscribe in self._unsubscribe.values():
            unsubscribe()
        self._unsubscribe.clear()
        self._items.clear()


def _time_of(stream: str) -> Callable[[Any], float]:
    """Board time [s] of a stream's item."""
    if stream == "frames":
        return lambda frame: frame.board_time_us * 1e-6
    if stream == "estimates":
        return lambda sample: float(sample.time_s)
    return lambda item: float(item[0])


def _flows(runtime: ConsoleRuntime) -> ConsoleFlows:
    if runtime.flows is None:
        raise ScopeChannelError("NOT_STARTED", "the console is still starting")
    return runtime.flows


def _safe(read: Callable[[Any], float], item: Any) -> float:
    # A derived value that cannot be computed for one sample shows as a gap, not an error.
    try:
        return read(item)
    except (ArithmeticError, ValueError, TypeError):
        return float("nan")


def scope_router(runtime: ConsoleRuntime) -> APIRouter:
    """The scope's page, channel list and binary websocket (the app's token middleware
    guards the HTTP routes; the websocket checks the token itself)."""
    router = APIRouter()
    settings = runtime.settings

    def catalog() -> dict[str, ScopeChannel]:
        flows = runtime.flows
        return channel_catalog(runtime.hub.names, calc_specs(flows) if flows else ())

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
        if not await admit_websocket(ws, settings.token):
            return
        await _serve_scope(ws, ScopeConnection(runtime, catalog))

    @router.post("/api/scope/derived")
    async def add_derived(request: Request) -> JSONResponse:
        """Add a derived channel: ``{name, op, a, b, scale}`` -> the new channel."""
        try:
            body = json.loads(await request.body())
        except ValueError as err:
            return _refusal(ScopeChannelError("BAD_MESSAGE", f"not JSON: {err}"))
        try:
            chans = catalog()
            kinds = {n: c.kind for n, c in chans.items()}
            units = {n: c.unit for n, c in chans.items()}
            spec = add_calc(_flows(runtime), body, kinds, units)
        except ScopeChannelError as err:
            return _refusal(err)
        return JSONResponse({"channel": catalog()[f"{CALC}.{spec.name}"].to_json(),
                             "definition": spec.to_json()})  # fmt: skip

    @router.delete("/api/scope/derived/{name}")
    async def remove_derived(name: str) -> JSONResponse:
        """Remove a derived channel (its flow leaves the graph; scopes stop receiving it)."""
        try:
            remove_calc(_flows(runtime), name)
        except ScopeChannelError as err:
            return _refusal(err, 404 if err.code == "UNKNOWN_CHANNEL" else 400)
        return JSONResponse({"removed": f"{CALC}.{name}"})

    return router


def _refusal(err: ScopeChannelError, status: int = 400) -> JSONResponse:
    body = {"error": {**err.to_json(), "channels": list(err.channels)}}
    return JSONResponse(body, status_code=status)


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
