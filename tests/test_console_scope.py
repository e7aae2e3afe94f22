"""The scope stream and page against the real console and the real emulator over loopback.

The binary layout is decoded here by hand (struct), independently of console/scope.py, as
docs/console.md ("Scope stream") writes it down.
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import fields, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.sync.connection import Connection

from console.scope import BACKLOG_FRAMES, ScopeConnection, channel_catalog
from console.serve import ConsoleServer
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, BoardConfig, Telemetry
from tests.browser import launch, needs_chromium
from tests.console_harness import TOKEN, WsClient, running_console

DEFAULTS = {f.name: getattr(BoardConfig(), f.name) for f in fields(BoardConfig)}


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ConsoleServer]:
    with running_console(tmp_path / "flash") as (server, _emu):
        yield server


def scope_socket(server: ConsoleServer, token: str = TOKEN) -> ClientConnection:
    return connect(
        f"ws://{server.host}:{server.port}/ws/scope?token={token}", proxy=None, open_timeout=5
    )


def text_reply(ws: Connection, timeout: float = 3.0) -> dict[str, Any]:
    """The next text message (binary frames in between are skipped)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        data = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(data, str):
            reply: dict[str, Any] = json.loads(data)
            return reply
    raise AssertionError("no text reply in time")


def decode(frame: bytes) -> tuple[int, int, list[tuple[int, list[float], list[float], int]]]:
    """(seq, generation, [(index, times, values, dropped)]) of one binary frame."""
    magic, version, count, seq, generation = struct.unpack_from("<4sHHII", frame, 0)
    assert (magic, version) == (b"JSCP", 1)
    offset, blocks = 16, []
    for _ in range(count):
        index, flags, n, dropped, reserved = struct.unpack_from("<HHIII", frame, offset)
        assert flags == 0 and reserved == 0
        offset += 16
        times = list(struct.unpack_from(f"<{n}d", frame, offset))
        offset += 8 * n
        values = list(struct.unpack_from(f"<{n}f", frame, offset))
        offset += 4 * n + (4 if n % 2 else 0)
        assert offset % 8 == 0
        blocks.append((index, times, values, dropped))
    assert offset == len(frame)
    return seq, generation, blocks


def collect(ws: Connection, seconds: float) -> list[tuple[int, int, list[Any]]]:
    """Every binary frame received during ``seconds``, decoded."""
    frames = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        try:
            data = ws.recv(timeout=left)
        except TimeoutError:
            break
        if isinstance(data, bytes):
            frames.append(decode(data))
    return frames


def _board_span(frames: list[tuple[int, int, list[Any]]]) -> float:
    """The board time [s] the first channel's samples of ``frames`` cover."""
    times = [t for _seq, _generation, blocks in frames for t in blocks[0][1]]
    return max(times) - min(times) if times else 0.0


def collect_board_time(
    ws: Connection, seconds: float, frames: list[tuple[int, int, list[Any]]] | None = None
) -> list[tuple[int, int, list[Any]]]:
    """``frames`` and those that follow until they cover ``seconds`` of the board's time
    (its first channel's), however long a slow machine takes (at most 10 s more)."""
    frames = list(frames or [])
    deadline = time.monotonic() + 10.0
    while _board_span(frames) < seconds and time.monotonic() < deadline:
        frames += collect(ws, 0.1)
    return frames


def test_channels_are_listed(server: ConsoleServer) -> None:
    body = httpx.get(f"{server.base_url}/api/scope/channels", params={"token": TOKEN}).json()
    names = {c["name"] for c in body["channels"]}
    assert {"Bench.position", "Bench.deflection", "Bench.joint_angle_rad"} <= names
    assert "Bench.board_time_us" not in names
    assert body["boards"] == {"Bench": 1000.0} and body["version"] == 1
    page = httpx.get(f"{server.base_url}/scope", params={"token": TOKEN})
    assert page.status_code == 200 and "scope.js" in page.text


def test_stream_delivers_every_sample_at_2_khz(server: ConsoleServer) -> None:
    op = WsClient(server)
    try:
        assert op.request("take_control")["ok"]
        assert op.request("write_config", board="Bench", config={**DEFAULTS, "bcast_period": 1})[
            "ok"
        ]
    finally:
        op.close()
    with scope_socket(server) as ws:
        assert text_reply(ws)["type"] == "hello"
        channels = ["Bench.position", "Bench.temp_c"]
        ws.send(json.dumps({"type": "subscribe", "id": 7, "channels": channels}))
        reply = text_reply(ws)
        assert reply["type"] == "subscribed" and reply["id"] == 7
        assert [c["name"] for c in reply["channels"]] == ["Bench.position", "Bench.temp_c"]
        collect(ws, 0.3)  # the new rate is under way
        frames = collect(ws, 1.0)
        # ~60 frames a second (of wall time), each with both channels on the same stamps;
        # then on to a second of the board's time, however long a slow machine takes.
        per_second = len(frames)
        frames = collect_board_time(ws, 1.0, frames)
    assert 40 <= per_second <= 80, per_second
    times: list[float] = []
    for _seq, generation, blocks in frames:
        assert generation == reply["generation"]
        assert [b[0] for b in blocks] == [0, 1]
        assert blocks[0][1] == blocks[1][1]
        assert all(20 < v < 120 for v in blocks[1][2])  # temperature in deg C
        times += blocks[0][1]
    seqs = [f[0] for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(times) > 1500, len(times)
    # Board time only grows, by one 0.5 ms period per sample: the median step, since an
    # emulator that fell 50 ms behind on a loaded machine resyncs its clock with one jump.
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert all(step > 0 for step in steps)
    assert statistics.median(steps) == pytest.approx(0.0005, rel=0.1)


def test_bad_subscribe_is_refused_and_the_stream_continues(server: ConsoleServer) -> None:
    with scope_socket(server) as ws:
        text_reply(ws)
        ws.send(json.dumps({"type": "subscribe", "channels": ["Bench.deflection"]}))
        good = text_reply(ws)
        assert good["type"] == "subscribed"
        cases = {
            "{not json": "BAD_MESSAGE",
            json.dumps({"type": "subscribe", "channels": "Bench.position"}): "BAD_MESSAGE",
            json.dumps({"type": "subscribe", "channels": [], "rate": 5}): "BAD_MESSAGE",
            json.dumps({"type": "unsubscribe"}): "BAD_MESSAGE",
            json.dumps({"type": "subscribe", "channels": ["Bench.nope", "Hip.position"]}): (
                "UNKNOWN_CHANNEL"
            ),
        }
        for raw, code in cases.items():
            ws.send(raw)
            error = text_reply(ws)
            assert (error["type"], error["code"]) == ("error", code), raw
        ws.send(b"\x00\x01")
        assert text_reply(ws)["code"] == "BAD_MESSAGE"
        # Nothing changed: the same subscription keeps streaming.
        frames = collect_board_time(ws, 0.4)
        assert frames and all(g == good["generation"] for _s, g, _b in frames)
        assert sum(len(b[0][1]) for _s, _g, b in frames) > 200


def test_unknown_channels_are_named(server: ConsoleServer) -> None:
    with scope_socket(server) as ws:
        text_reply(ws)
        ws.send(json.dumps({"type": "subscribe", "channels": ["Bench.position", "Bench.nope"]}))
        error = text_reply(ws)
        assert error["code"] == "UNKNOWN_CHANNEL" and error["channels"] == ["Bench.nope"]
        assert "Bench.nope" in error["message"]


def test_the_token_is_required(server: ConsoleServer) -> None:
    for token in ("wrong", ""):
        with scope_socket(server, token) as ws, pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=3)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
    assert httpx.get(f"{server.base_url}/api/scope/channels").status_code == 401
    assert httpx.get(f"{server.base_url}/scope").status_code == 401


def test_observer_and_power_terms_stream_as_channels(server: ConsoleServer) -> None:
    with scope_socket(server) as ws:
        text_reply(ws)
        channels = ["Bench.position", "Bench.observer.q_r", "Bench.power.p_s", "Bench.power.total"]
        ws.send(json.dumps({"type": "subscribe", "channels": channels}))
        reply = text_reply(ws)
        assert [c["kind"] for c in reply["channels"]] == ["telemetry", "observer", "power", "power"]
        collect(ws, 0.3)
        frames = collect_board_time(ws, 1.0)
    position: dict[float, float] = {}
    q_r: dict[float, float] = {}
    power: list[float] = []
    for _seq, _generation, blocks in frames:
        position.update(zip(blocks[0][1], blocks[0][2], strict=True))
        q_r.update(zip(blocks[1][1], blocks[1][2], strict=True))
        assert blocks[2][1] == blocks[1][1] == blocks[3][1]  # one estimate, all its terms
        power += blocks[2][2]
    # An estimate of every frame, stamped with that frame's board time.
    shared = set(position) & set(q_r)
    assert len(q_r) > 700 and len(shared) > 0.95 * len(q_r), (len(q_r), len(shared))
    # The rotor estimate follows the encoder (the bench rests: within 1 mrad).
    assert all(abs(q_r[t] - position[t] / COUNTS_PER_RAD) < 1e-3 for t in shared)
    assert all(math.isfinite(p) for p in power)


def test_a_derived_channel_is_added_streamed_and_removed(server: ConsoleServer) -> None:
    api = f"{server.base_url}/api/scope/derived"

    def post(body: object) -> httpx.Response:
        return httpx.post(api, params={"token": TOKEN}, content=json.dumps(body), timeout=5)

    twice = post({"name": "twice", "op": "scale", "a": "Bench.position", "scale": 2})
    assert twice.status_code == 200, twice.text
    assert twice.json()["channel"]["name"] == "calc.twice"
    diff = post({"name": "lag", "op": "difference", "a": "Bench.rotor_angle_rad",
                 "b": "Bench.observer.q_r"})  # fmt: skip
    assert diff.status_code == 200, diff.text
    chained = post({"name": "lag_mrad", "op": "scale", "a": "calc.lag", "scale": 1000})
    assert chained.status_code == 200, chained.text
    listed = httpx.get(f"{server.base_url}/api/scope/channels", params={"token": TOKEN}).json()
    assert {"calc.twice", "calc.lag", "calc.lag_mrad"} <= {c["name"] for c in listed["channels"]}
    flows = httpx.get(f"{server.base_url}/api/flows", params={"token": TOKEN}).json()["flows"]
    assert {"calc.twice", "calc.lag"} <= {f["name"] for f in flows}
    # Refusals say what is wrong and change nothing.
    for body, code in [
        ({"name": "twice", "op": "scale", "a": "Bench.position"}, "DUPLICATE"),
        ({"name": "9x", "op": "scale", "a": "Bench.position"}, "BAD_MESSAGE"),
        ({"name": "x", "op": "power", "a": "Bench.position"}, "BAD_MESSAGE"),
        ({"name": "x", "op": "sum", "a": "Bench.position", "b": "Bench.nope"}, "UNKNOWN_CHANNEL"),
        ({"name": "x", "op": "scale", "a": "Bench.position", "scale": "2"}, "BAD_MESSAGE"),
        ({"name": "x", "op": "scale", "a": "Bench.position", "scale": 1e300}, "BAD_MESSAGE"),
        ({"name": "x", "op": "scale", "a": "Bench.position", "offset": 1}, "BAD_MESSAGE"),
    ]:
        refused = post(body)
        assert refused.status_code == 400 and refused.json()["error"]["code"] == code, body
    nan_body = '{"name": "x", "op": "scale", "a": "Bench.position", "scale": NaN}'
    nan = httpx.post(api, params={"token": TOKEN}, content=nan_body, timeout=5)
    assert nan.status_code == 400 and nan.json()["error"]["code"] == "BAD_MESSAGE"

    with scope_socket(server) as ws:
        text_reply(ws)
        wanted = ["Bench.position", "calc.twice", "calc.lag_mrad"]
        ws.send(json.dumps({"type": "subscribe", "channels": wanted}))
        assert text_reply(ws)["type"] == "subscribed"
        collect(ws, 0.3)
        frames = collect_board_time(ws, 0.6)
        position: dict[float, float] = {}
        doubled: dict[float, float] = {}
        for _seq, _generation, blocks in frames:
            position.update(zip(blocks[0][1], blocks[0][2], strict=True))
            doubled.update(zip(blocks[1][1], blocks[1][2], strict=True))
            assert all(abs(v) < 50 for v in blocks[2][2])  # encoder vs estimate, in mrad
        shared = set(position) & set(doubled)
        assert len(doubled) > 400 and len(shared) > 0.95 * len(doubled)
        assert all(doubled[t] == 2 * position[t] for t in shared)
        # Removal: a channel read by another is refused; then both go, and stop streaming.
        url = f"{api}/lag"
        in_use = httpx.delete(url, params={"token": TOKEN}, timeout=5)
        assert in_use.status_code == 400 and in_use.json()["error"]["code"] == "IN_USE"
        for name in ("lag_mrad", "lag", "twice"):
            gone = httpx.delete(f"{api}/{name}", params={"token": TOKEN}, timeout=5)
            assert gone.status_code == 200, gone.text
        collect(ws, 0.2)
        after = collect_board_time(ws, 0.3)
        assert after and all(not b[1][1] and not b[2][1] for _s, _g, b in after)
        assert sum(len(b[0][1]) for _s, _g, b in after) > 100  # the position keeps streaming
    again = httpx.delete(f"{api}/twice", params={"token": TOKEN}, timeout=5)
    assert again.status_code == 404
    flows = httpx.get(f"{server.base_url}/api/flows", params={"token": TOKEN}).json()["flows"]
    assert not [f for f in flows if f["name"].startswith("calc.")]


class _FakeClient:
    """A board client stand-in: holds the connection's frame callback."""

    def __init__(self) -> None:
        self.callbacks: list[Callable[[TelemetryFrame], object]] = []

    def subscribe(self, callback: Callable[[TelemetryFrame], object]) -> Callable[[], None]:
        self.callbacks.append(callback)
        return lambda: self.callbacks.remove(callback)


def test_a_slow_browser_loses_the_oldest_frames_counted() -> None:
    client = _FakeClient()
    runtime = SimpleNamespace(hub=SimpleNamespace(client=lambda name: client))
    conn = ScopeConnection(cast(Any, runtime), channel_catalog(["Bench"]))
    catalog = conn.catalog
    conn.subscribe([catalog["Bench.position"], catalog["Bench.joint_angle_rad"]])
    zero = Telemetry(**{f.name: 0 for f in fields(Telemetry)})
    for k in range(BACKLOG_FRAMES + 100):
        telemetry = replace(zero, position=k, twin_pos=2 * k)
        client.callbacks[0](TelemetryFrame("Bench", k, 1000 + 500 * k, 0, telemetry))
    _seq, _generation, blocks = decode(conn.take_frame() or b"")
    (i0, t0, v0, d0), (i1, t1, v1, d1) = blocks
    assert (i0, i1, d0, d1) == (0, 1, 100, 100) and conn.dropped_total == 100
    assert len(v0) == BACKLOG_FRAMES and v0[0] == 100 and t0[0] == pytest.approx(0.001 + 50e-3)
    assert t1 == t0 and v1[-1] == pytest.approx(2 * (BACKLOG_FRAMES + 99) / COUNTS_PER_RAD)
    # Nothing new: an empty frame; closing stops the collection.
    assert decode(conn.take_frame() or b"")[2][0][1:] == ([], [], 0)
    conn.close()
    assert client.callbacks == []


# -- the page in a real Chromium -----------------------------------------------------------

TRACE_PIXELS = """() => {
  const c = document.querySelector('.plot-canvas');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;  // pixels of the first trace colour, #4ea1ff
  for (let i = 0; i < d.length; i += 4) if (d[i] < 140 && d[i + 1] > 120 && d[i + 2] > 200) n++;
  return n;
}"""
#: Middle of the last 2000 samples of a channel (a level the sine crosses).
MIDDLE = """(name) => {
  const r = window.jimiScope.rings.get(name);
  let lo = Infinity, hi = -Infinity;
  for (let i = r.n - 2000; i < r.n; i++) {
    lo = Math.min(lo, r.value(i));
    hi = Math.max(hi, r.value(i));
  }
  return (lo + hi) / 2;
}"""
#: Mismatches of ring.js against brute force after the ring has wrapped many times.
RING_CHECK = """async () => {
  const { Ring } = await import('/static/ring.js');
  const { rangeOf } = await import('/static/decimate.js');
  const r = new Ring(1000), t = [], v = [];
  for (let i = 0; i < 5000; i++) { t.push(i * 0.001); v.push(Math.sin(i * 0.37) * 100 + i % 7); }
  for (let k = 0; k < 5000; k += 333) r.push(t.slice(k, k + 333), v.slice(k, k + 333));
  let bad = r.first === 5000 - r.cap && r.length === r.cap ? 0 : 1000;
  for (let j = 0; j < 300; j++) {
    const a = r.first + Math.floor(Math.random() * r.length);
    const b = a + Math.floor(Math.random() * (r.n - a));
    let lo = Infinity, hi = -Infinity;
    for (let i = a; i < b; i++) {
      lo = Math.min(lo, Math.fround(v[i]));
      hi = Math.max(hi, Math.fround(v[i]));
    }
    const mm = r.minMax(a, b, [0, 0]);
    if (b > a && (mm[0] !== lo || mm[1] !== hi)) bad++;
    if (r.lowerBound(t[a] - 1e-4) !== a || r.time(a) !== t[a]) bad++;
    const [x, y] = rangeOf(r, t[a] - 1e-4, b > a ? t[b - 1] + 1e-4 : t[a] - 1e-4);
    if (b > a && (x !== lo || y !== hi)) bad++;
  }
  return bad;
}"""
#: [mismatches, columns summarised, columns shown] of the column cache (columns.js) against
#: brute force over every sample, while a live 1 s view drawn as the page draws it
#: (drawTrace) scrolls over a ring, on a board clock hours in, that wraps many times and
#: holds gaps (NaN): per column min, max, first, last and the gap flags.
COLUMNS_CHECK = """async () => {
  const { Ring } = await import('/static/ring.js');
  const { Columns, SAMPLES, GAP_BEFORE, GAP_AFTER } = await import('/static/columns.js');
  const { drawTrace } = await import('/static/decimate.js');
  const { TraceLayer } = await import('/static/trace_layer.js');
  const r = new Ring(2000), cols = new Columns(), width = 300, layer = new TraceLayer();
  const ctx = document.createElement('canvas').getContext('2d');
  let i = 0, bad = 0, shown = 0;
  for (let frame = 0; frame < 400; frame++) {
    const t = [], v = [];
    for (let m = Math.floor(Math.random() * 40); m > 0; m--, i++) {
      t.push(22595.1676 + i * 0.001 + (frame % 7 === 3 ? 0.0004 : 0));
      v.push(i % 97 === 5 ? NaN : Math.sin(i * 0.05) + Math.random() * 0.1);
    }
    r.push(t, v);
    if (r.n === 0) continue;
    const t1 = r.lastTime();
    layer.begin(width, 100);
    drawTrace(ctx, layer, r, t1 - 1, t1, 0, width, (y) => 50 - 20 * y, '#4ea1ff', cols);
    if (!(cols.dt > 0)) continue;  // few samples yet: drawn sample to sample
    const dt = cols.dt, k0 = Math.floor((t1 - 1) / dt), k1 = Math.ceil(t1 / dt);
    shown += k1 - k0;
    for (let k = k0; k < k1; k++) {
      const a = r.lowerBound(k * dt), b = r.lowerBound((k + 1) * dt);
      let lo = Infinity, hi = -Infinity, first = NaN, last = NaN, flags = 0, seen = false;
      for (let j = a; j < b; j++) {
        const x = r.value(j);
        if (x !== x) { if (!seen) flags |= GAP_BEFORE; flags |= GAP_AFTER; continue; }
        if (!seen) first = x;
        seen = true;
        last = x;
        flags &= ~GAP_AFTER;
        lo = Math.min(lo, x);
        hi = Math.max(hi, x);
      }
      if (seen) flags |= SAMPLES;
      const c = k & cols.mask;
      if (cols.flags[c] !== flags) { bad++; continue; }
      if (seen && (cols.min[c] !== lo || cols.max[c] !== hi || cols.first[c] !== first
                   || cols.last[c] !== last)) bad++;
    }
  }
  return [bad, cols.total, shown];
}"""
#: Milliseconds to draw 8 channels of 60 s at 2 kHz on a 1336 px wide plot, per frame: the
#: first frame summarises every column, a scrolling one (10 new samples each) only the new.
DRAW_BENCH = """async () => {
  const { Ring } = await import('/static/ring.js');
  const { Columns } = await import('/static/columns.js');
  const { drawTrace } = await import('/static/decimate.js');
  const { TraceLayer } = await import('/static/trace_layer.js');
  const rings = [], cols = [];
  for (let k = 0; k < 8; k++) {
    const r = new Ring(130000), t = new Float64Array(120000), v = new Float32Array(120000);
    for (let i = 0; i < t.length; i++) {
      t[i] = i / 2000;
      v[i] = Math.sin(i / (50 + k)) + 0.1 * Math.random();
    }
    r.push(t, v);
    rings.push(r);
    cols.push(new Columns());
  }
  const c = document.createElement('canvas'); c.width = 1400; c.height = 260;
  const ctx = c.getContext('2d'), layer = new TraceLayer();
  const yOf = (y) => 130 - y * 100, out = {};
  const frame = (t0, t1) => {
    ctx.clearRect(0, 0, 1400, 260);
    layer.begin(1336, 260);
    for (let k = 0; k < 8; k++) {
      drawTrace(ctx, layer, rings[k], t0, t1, 64, 1336, yOf, '#4ea1ff', cols[k]);
    }
    layer.end(ctx, 64, 0);
    ctx.getImageData(0, 0, 1, 1);  // wait for the canvas to finish drawing
  };
  for (const [label, span] of [['60s', 60], ['1s', 1]]) {
    let t0 = performance.now();
    frame(60 - span, 60);
    out[label] = performance.now() - t0;
    t0 = performance.now();
    const reps = 20;
    for (let j = 1; j <= reps; j++) {
      const t = [], v = [];
      for (let i = 0; i < 10; i++) { t.push(60 + (10 * j + i) / 2000); v.push(Math.sin(i)); }
      for (const r of rings) r.push(t, v);
      frame(60 + j / 200 - span, 60 + j / 200);
    }
    out[label + ' scrolling'] = (performance.now() - t0) / reps;
  }
  return out;
}"""


#: The board's telemetry period at its default ``bcast_period`` (half-ms) [s].
PERIOD_S = BoardConfig().bcast_period * 5e-4


class Recorder:
    """A second scope connection recording ``channels`` (board time -> value) in a thread,
    while the page under test runs (``async with``)."""

    def __init__(self, server: ConsoleServer, channels: list[str]) -> None:
        self._values: list[dict[float, float]] = [{} for _ in channels]
        # The test reads while the thread writes: a read iterating a dict that grows under
        # it raises, so both go through the lock.
        self._lock = threading.Lock()
        self._ws = scope_socket(server)
        text_reply(self._ws)
        self._ws.send(json.dumps({"type": "subscribe", "channels": channels}))
        assert text_reply(self._ws)["type"] == "subscribed"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scope recorder")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            if isinstance(data, bytes):
                with self._lock:
                    for index, times, values, _dropped in decode(data)[2]:
                        self._values[index].update(zip(times, values, strict=True))

    def values(self, index: int) -> dict[float, float]:
        """A copy of channel ``index``'s samples so far (board time -> value)."""
        with self._lock:
            return dict(self._values[index])

    async def __aenter__(self) -> Recorder:
        self._thread.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._ws.close()


async def scope_value(page: Any, expr: str) -> Any:
    """Evaluate ``expr`` with ``s`` bound to the page's scope (window.jimiScope)."""
    return await page.evaluate(f"() => {{ const s = window.jimiScope; return {expr}; }}")


def samples_of(name: str) -> str:
    return f"(s.rings.get('{name}')?.n ?? 0)"


@needs_chromium
async def test_scope_page(tmp_path: Path, artifacts: Path) -> None:
    from playwright.async_api import async_playwright, expect

    with running_console(tmp_path / "flash") as (server, emu):
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"] and op.request("move", board="Bench")["ok"]
            here = op.board_state(lambda b: b["frame"]["armed"])["frame"]["values"]["position"]
            sine = op.request("command", board="Bench", mode="SINE_BOUNCE", position=here)
            assert sine["ok"], sine
            started = time.monotonic()
            recorder = Recorder(server, ["Bench.position", "Bench.deflection"])
            async with recorder, async_playwright() as pw:
                browser = await launch(pw)
                page = await browser.new_page(viewport={"width": 1500, "height": 900})
                # The main page links the scope; its visit leaves the token cookie that the
                # scope page and its websocket then use.
                await page.goto(server.url)
                await expect(page.locator("#scope-link")).to_have_attribute("href", "/scope")
                errors: list[str] = []
                page.on("pageerror", lambda err: errors.append(str(err)))
                await page.goto(f"{server.base_url}/scope")
                await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
                # A second plot with another channel; the first shows the position.
                await page.click("#add-plot")
                second = page.locator(".plot").nth(1)
                await second.locator(".add-channel").select_option("Bench.deflection")
                await expect(
                    second.locator('.chan[data-channel="Bench.deflection"]')
                ).to_be_visible()
                position, deflection = samples_of("Bench.position"), samples_of("Bench.deflection")
                enough = f"{position} > 1200 && {deflection} > 200"
                await page.wait_for_function(
                    f"() => {{ const s = window.jimiScope; return {enough}; }}"
                )
                assert await page.evaluate(TRACE_PIXELS) > 100

                # Pause: the view holds still while the buffer keeps filling.
                await page.click("#pause")
                await expect(page.locator("#view-state")).to_have_text("pause")
                t1, n = await scope_value(page, f"[s.lastView.t1, {samples_of('Bench.position')}]")
                grown = f"{samples_of('Bench.position')} > {n + 200}"
                await page.wait_for_function(
                    f"() => {{ const s = window.jimiScope; return {grown}; }}"
                )
                assert await scope_value(page, "s.lastView.t1") == t1
                await page.click("#pause")
                await expect(page.locator("#view-state")).to_have_text("live")

                # Single shot on the sine's centre: arms, fires, and stops the view there.
                level = await page.evaluate(MIDDLE, "Bench.position")
                await page.select_option("#trig-channel", "Bench.position")
                await page.fill("#trig-level", str(level))
                await page.select_option("#trig-mode", "single")
                await page.click("#trig-arm")
                await expect(page.locator("#trig-state")).to_contain_text("armed")
                await expect(page.locator("#trig-state")).to_contain_text("fired", timeout=4000)
                await expect(page.locator("#view-state")).to_have_text("trigger")
                t_trig, t0, t1 = await scope_value(
                    page, "[s.trigger.time, s.lastView.t0, s.lastView.t1]"
                )
                assert t0 < t_trig < t1 and (t_trig - t0) == pytest.approx(0.25 * (t1 - t0))

                # Cursors read the frozen view; CSV export gives its rows.
                box = await page.locator(".plot-canvas").first.bounding_box()
                assert box is not None
                await page.mouse.click(box["x"] + 300, box["y"] + 100)
                await page.keyboard.down("Shift")
                await page.mouse.click(box["x"] + 900, box["y"] + 100)
                await page.keyboard.up("Shift")
                await expect(page.locator("#cursor-times")).not_to_contain_text("Δt –")
                row = page.locator('#cursor-table tr[data-channel="Bench.position"] td')
                await expect(row.nth(3)).not_to_have_text("–")
                async with page.expect_download() as download:
                    await page.click("#export")
                csv = Path(await (await download.value).path()).read_text().splitlines()
                assert csv[0] == "time_s,Bench.position,Bench.deflection"
                assert all(len(line.split(",")) == 3 for line in csv[1:])
                # Every row is a frame the board sent, as a second scope connection recorded
                # it, and every recorded frame of the visible window is a row.
                t0, t1 = await scope_value(page, "[s.lastView.t0, s.lastView.t1]")
                rows = [[float(x) for x in line.split(",")] for line in csv[1:]]
                position, deflection = recorder.values(0), recorder.values(1)
                assert all(position[t] == p and deflection[t] == d for t, p, d in rows)
                assert [r[0] for r in rows] == sorted(t for t in position if t0 <= t < t1)
                # A 1 s window at the default 1 kHz: a row every board period, but where the
                # emulator itself resynced (a loaded machine; the board's clock jumped there).
                times = [t0] + [r[0] for r in rows] + [t1]
                holes = [(a, b) for a, b in itertools.pairwise(times) if b - a > PERIOD_S * 1.5]
                resyncs = [
                    (s.deadline_ns * 1e-9, s.end_ns * 1e-9) for s in emu.stalls() if s.overrun
                ]
                unexplained = [
                    (a, b)
                    for a, b in holes
                    if not any(start < b and a < end + PERIOD_S for start, end in resyncs)
                ]
                assert unexplained == [], (len(rows), unexplained, resyncs)
                if not holes:
                    assert len(rows) > 900  # the window is whole (it starts between frames)
                await page.screenshot(path=str(artifacts / "scope.png"))
                assert await page.evaluate(RING_CHECK) == 0
                # Each frame summarises only the columns that are new (or still filling).
                bad, computed, shown = await page.evaluate(COLUMNS_CHECK)
                assert bad == 0 and computed < shown / 10, (bad, computed, shown)  # resets included
                bench = await page.evaluate(DRAW_BENCH)
                print("draw ms per frame, 8 channels x 60 s:", bench)
                assert bench["60s"] > 0 and bench["1s"] > 0  # measured, not judged here
                assert not errors, errors
                await browser.close()
            print(f"browser part: {time.monotonic() - started:.1f} s")
        finally:
            op.close()


#: Rows [first, last] of the trace area (right of the labels, above the time axis) in the
#: first trace colour (#4ea1ff; the labels' anti-aliasing has bluish pixels too), and the
#: trace area's height.
TRACE_ROWS = """() => {
  const c = document.querySelector('.plot-canvas');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const left = 64, h = c.height - 18;
  const near = (i, r, g, b) =>
    Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 60;
  let top = Infinity, bottom = -Infinity;
  for (let row = 0; row < h; row++) {
    for (let col = left + 1; col < c.width; col++) {
      if (near(4 * (row * c.width + col), 78, 161, 255)) {
        top = Math.min(top, row);
        bottom = Math.max(bottom, row);
      }
    }
  }
  return [top, bottom, h];
}"""


#: Resolves after two animation frames (the plots have drawn what was set before).
TWO_FRAMES = "() => new Promise((ok) => requestAnimationFrame(() => requestAnimationFrame(ok)))"
#: [mismatches, compared]: the last 300 samples of calc.twice against 2 x the position
#: sample with the same board time.
DOUBLED = """() => {
  const s = window.jimiScope, d = s.rings.get('calc.twice'), p = s.rings.get('Bench.position');
  let bad = 0, seen = 0;
  for (let i = d.n - 300; i < d.n; i++) {
    const j = p.lowerBound(d.time(i));
    if (j >= p.n || p.time(j) !== d.time(i)) { bad++; continue; }
    if (d.value(i) !== 2 * p.value(j)) bad++;
    seen++;
  }
  return [bad, seen];
}"""
#: The position channel's ring, in page scripts.
POSITION = "s.rings.get('Bench.position')"


async def wait_scope(page: Any, condition: str, timeout: float = 5000) -> None:
    """Wait until ``condition`` (JS with ``s`` the scope) holds."""
    script = f"() => {{ const s = window.jimiScope; return {condition}; }}"
    await page.wait_for_function(script, timeout=timeout)


@needs_chromium
async def test_scope_zooms_while_streaming_fixes_y_and_retriggers(tmp_path: Path) -> None:
    from playwright.async_api import async_playwright, expect

    with running_console(tmp_path / "flash") as (server, _emu):
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"] and op.request("move", board="Bench")["ok"]
            armed = op.board_state(lambda b: b["frame"]["armed"], timeout=10)
            here = armed["frame"]["values"]["position"]
            assert op.request("command", board="Bench", mode="SINE_BOUNCE", position=here)["ok"]
            async with async_playwright() as pw:
                browser = await launch(pw)
                page = await browser.new_page(viewport={"width": 1500, "height": 900})
                errors: list[str] = []
                page.on("pageerror", lambda err: errors.append(str(err)))
                await page.goto(f"{server.url.split('?')[0]}scope?token={TOKEN}")
                await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
                n = samples_of("Bench.position")
                await wait_scope(page, f"{n} > 1500")

                # Zoom in with the wheel about the pointer, while samples keep arriving.
                canvas = page.locator(".plot-canvas").first
                box = await canvas.bounding_box()
                assert box is not None
                x = box["x"] + 64 + (box["width"] - 64) * 0.75  # 3/4 across the traces
                await page.mouse.move(x, box["y"] + box["height"] / 2)
                # The live view scrolls: note what the plot showed when the wheel turned.
                await page.evaluate("""() => document.addEventListener('wheel', () => {
                    const v = window.jimiScope.plots[0].lastView;
                    window.atWheel = [v.t0, v.t1];
                }, { capture: true })""")
                await page.mouse.wheel(0, -100)
                await expect(page.locator("#view-state")).to_have_text("zoomed")
                # (s.frozen is the zoomed window at once; lastView follows at the next frame.)
                t0, t1, count = await scope_value(page, f"[s.frozen.t0, s.frozen.t1, {n}]")
                before = await page.evaluate("window.atWheel")
                assert t1 - t0 == pytest.approx(0.8 * (before[1] - before[0]), rel=1e-6)
                pointer_t = before[0] + 0.75 * (before[1] - before[0])
                assert (pointer_t - t0) / (t1 - t0) == pytest.approx(0.75, abs=0.01)
                await wait_scope(page, f"{n} > {count + 300}")  # the buffer keeps filling
                assert await scope_value(page, "[s.lastView.t0, s.lastView.t1]") == [t0, t1]
                assert await scope_value(page, "[s.frozen.t0, s.frozen.t1]") == [t0, t1]
                assert await page.evaluate(TRACE_PIXELS) > 50  # and the zoomed view is drawn
                await page.mouse.wheel(0, -100)
                second = 0.64 * (before[1] - before[0])
                await wait_scope(page, f"Math.abs(s.frozen.t1 - s.frozen.t0 - {second}) < 1e-9")
                # Drag across the middle: the view becomes the dragged span.
                y = box["y"] + box["height"] / 2
                xa, xb = box["x"] + 64 + 200, box["x"] + 64 + 600
                span_t = await scope_value(page, "[s.frozen.t0, s.frozen.t1]")
                await wait_scope(page, f"s.lastView.t0 === {span_t[0]}")  # drawn: the plot maps it
                width = box["width"] - 64
                await page.mouse.move(xa, y)
                await page.mouse.down()
                await page.mouse.move(xb, y, steps=5)
                await page.mouse.up()
                want = [span_t[0] + (span_t[1] - span_t[0]) * f for f in (200 / width, 600 / width)]
                got = await scope_value(page, "[s.frozen.t0, s.frozen.t1]")
                assert got == pytest.approx(want, abs=(span_t[1] - span_t[0]) / width)
                # A cursor in the zoomed view reads the sample under it.
                await page.mouse.click(box["x"] + 64 + 400, y)
                cursor = await scope_value(
                    page,
                    "[s.cursors.a, RING.value(RING.nearest(s.cursors.a))]".replace(
                        "RING", POSITION
                    ),
                )
                assert got[0] < cursor[0] < got[1]
                cell = page.locator('#cursor-table tr[data-channel="Bench.position"] td').nth(1)
                await expect(cell).not_to_have_text("–")
                assert float(await cell.text_content() or "nan") == pytest.approx(
                    cursor[1], rel=1e-5
                )
                # Resume: live again, at the time base.
                await page.click("#pause")
                await expect(page.locator("#view-state")).to_have_text("live")
                await wait_scope(page, "Math.abs(s.lastView.t1 - s.lastView.t0 - 1) < 1e-9")

                # Fixed y: the trace keeps to the band its values take in the fixed range.
                level = await page.evaluate(MIDDLE, "Bench.position")
                top, bottom, height = await page.evaluate(TRACE_ROWS)
                assert bottom - top > 0.7 * height  # auto: the sine fills the plot
                lo, hi = await scope_value(page, "s.plots[0].yRange")
                mid, half = (lo + hi) / 2, (hi - lo) / 2
                await page.uncheck(".plot .y-auto")
                # Fixing keeps the scale on screen, ready to edit.
                shown = [float(await page.input_value(f".plot .y-{end}")) for end in ("min", "max")]
                assert shown[1] > shown[0] and shown[0] < level < shown[1]
                await page.fill(".plot .y-max", str(shown[0] - 1))  # not a range: marked
                await expect(page.locator(".plot .y-max")).to_have_class("y-max invalid")
                await page.fill(".plot .y-min", str(mid - 4 * half))
                await page.fill(".plot .y-max", str(mid + 4 * half))
                await expect(page.locator(".plot .y-max")).to_have_class("y-max")
                y_lo, y_hi = mid - 4 * half, mid + 4 * half
                fixed = f"s.plots[0].yRange[0] === {y_lo} && s.plots[0].yRange[1] === {y_hi}"
                await wait_scope(page, fixed)
                await page.evaluate(TWO_FRAMES)  # drawn with it
                top, bottom, height = await page.evaluate(TRACE_ROWS)
                assert bottom - top < 0.3 * height, (top, bottom, height)
                assert 0.3 * height < (top + bottom) / 2 < 0.6 * height

                # Normal trigger, falling: it re-arms after each window and follows the sine.
                level = await page.evaluate(MIDDLE, "Bench.position")
                await page.select_option("#trig-channel", "Bench.position")
                await page.fill("#trig-level", str(level))
                await page.select_option("#trig-slope", "falling")
                await page.select_option("#trig-mode", "normal")
                await page.click("#trig-arm")
                times: list[float] = []
                deadline = time.monotonic() + 8
                while len(times) < 3 and time.monotonic() < deadline:
                    t = await scope_value(page, "s.trigger.time")
                    if t is not None and (not times or t != times[-1]):
                        times.append(t)
                    await page.wait_for_timeout(50)
                assert len(times) >= 3, times
                # Each is a falling crossing of the level in the recorded samples (the sine's
                # period in board time depends on how far the emulator lags on a busy machine).
                crossings = await page.evaluate(
                    """([name, level]) => {
                      const r = window.jimiScope.rings.get(name), out = [];
                      for (let i = r.first + 1; i < r.n; i++) {
                        const a = r.value(i - 1), b = r.value(i);
                        if (a > level && b <= level) out.push([r.time(i - 1), r.time(i)]);
                      }
                      return out;
                    }""",
                    ["Bench.position", level],
                )
                for t in times:  # between the two samples either side of a crossing
                    assert any(a - 1e-9 <= t <= b + 1e-9 for a, b in crossings), (t, crossings)
                assert all(b - a > 0.5 for a, b in itertools.pairwise(times)), times
                before_after = await scope_value(
                    page,
                    "[RING.value(RING.lowerBound(s.trigger.time) - 1), "
                    "RING.value(RING.lowerBound(s.trigger.time))]".replace("RING", POSITION),
                )
                assert before_after[0] > level >= before_after[1]  # a falling crossing
                view = await scope_value(page, "[s.trigger.time, s.lastView.t0, s.lastView.t1]")
                assert view[0] - view[1] == pytest.approx(0.25 * (view[2] - view[1]))
                await expect(page.locator("#view-state")).to_have_text("live")

                # A derived channel made in the page: a flow in the console's graph, plotted.
                await page.select_option("#trig-mode", "off")
                await page.select_option("#calc-op", "scale")
                await page.select_option("#calc-a", "Bench.position")
                await page.fill("#calc-scale", "2")
                await page.fill("#calc-name", "twice")
                await page.click("#calc-add")
                chip = page.locator('.plot .chan[data-channel="calc.twice"]')
                await expect(chip).to_be_visible()
                await wait_scope(page, f"{samples_of('calc.twice')} > 300")
                mismatches = await page.evaluate(DOUBLED)
                assert mismatches == [0, 300], mismatches
                flows = httpx.get(f"{server.base_url}/api/flows", params={"token": TOKEN}).json()
                assert "calc.twice" in {f["name"] for f in flows["flows"]}
                await page.click('#calc-list .chan[data-channel="calc.twice"] .chip-x')
                await expect(chip).to_have_count(0)
                await expect(page.locator("#scope-message")).to_contain_text("removed calc.twice")
                flows = httpx.get(f"{server.base_url}/api/flows", params={"token": TOKEN}).json()
                assert "calc.twice" not in {f["name"] for f in flows["flows"]}
                assert not errors, errors
                await browser.close()
        finally:
            op.close()
