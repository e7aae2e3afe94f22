"""The scope shows gaps as gaps: frames lost on the link break the trace instead of being
joined by a line across the missing time.

Server side: where a board's sequence numbers jump (and its time moved on), the stream
carries a NaN sample between the frames either side. Page side, in a real Chromium behind a
lossy link that blacks out: the drawn sub-paths (the plot's hook) and the canvas pixels.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from console.scope import ScopeConnection, channel_catalog
from console.scope_gaps import LastSample, find_gaps
from drivers.client import TelemetryFrame
from drivers.messages import BoardConfig, Telemetry
from tests.browser import launch, needs_chromium
from tests.console_harness import TOKEN, WsClient, linked_console
from tests.test_console_scope import (
    TWO_FRAMES,
    Recorder,
    _FakeClient,
    decode,
    scope_value,
    wait_scope,
)

MS = 1e-3


def test_a_sequence_jump_with_time_moving_on_is_a_gap() -> None:
    seqs = np.array([1, 2, 3, 6, 7])
    times = np.array([0, 1, 2, 5, 6]) * MS
    at, marks = find_gaps(seqs, times, None, 1 * MS)
    assert at.tolist() == [3] and marks == pytest.approx([3.5 * MS])
    # From the previous batch's last item on.
    at, marks = find_gaps(seqs, times, LastSample(-3, -4 * MS), 1 * MS)
    assert at.tolist() == [0, 3] and marks == pytest.approx([-2 * MS, 3.5 * MS])


def test_a_reply_between_frames_is_no_gap_and_numbers_wrap() -> None:
    # A reply took number 3: the time moved by one period only.
    at, _ = find_gaps(np.array([1, 2, 4, 5]), np.array([0, 1, 2, 3]) * MS, None, 1 * MS)
    assert at.tolist() == []
    # Across the u32 wrap, 0 follows 0xFFFFFFFF; 1 after 0xFFFFFFFE skips one.
    last = LastSample(0xFFFFFFFF, 0.0)
    assert find_gaps(np.array([0, 1]), np.array([1, 2]) * MS, last, 1 * MS)[0].tolist() == []
    last = LastSample(0xFFFFFFFE, 0.0)
    assert find_gaps(np.array([1]), np.array([3]) * MS, last, 1 * MS)[0].tolist() == [0]
    # An unknown period: every jump counts.
    assert find_gaps(np.array([1, 2, 4]), np.array([0, 1, 2]) * MS, None, None)[0].tolist() == [2]
    assert find_gaps(np.zeros(0), np.zeros(0), None, 1 * MS)[0].tolist() == []
    with pytest.raises(ValueError, match="2 sequence numbers for 3 times"):
        find_gaps(np.array([1, 2]), np.array([0, 1, 2]) * MS, None, None)


def test_lost_frames_reach_every_channel_as_one_nan_between_them() -> None:
    client = _FakeClient()
    client.config = BoardConfig(bcast_period=2)  # type: ignore[attr-defined]  # 1 kHz
    runtime = SimpleNamespace(hub=SimpleNamespace(client=lambda name: client))
    conn = ScopeConnection(cast(Any, runtime), channel_catalog(["Bench"]))
    catalog = conn.catalog
    conn.subscribe([catalog["Bench.position"], catalog["Bench.joint_angle_rad"]])
    zero = Telemetry(**{f.name: 0 for f in fields(Telemetry)})

    def send(seqs: range) -> None:
        for k in seqs:
            frame = TelemetryFrame("Bench", k, 1000 * k, 0, replace(zero, position=k))
            client.callbacks[0](frame)

    send(range(1, 11))
    send(range(21, 31))  # 11..20 lost
    (_, t0, v0, _), (_, t1, v1, _) = decode(conn.take_frame() or b"")[2]
    assert len(v0) == len(v1) == 21
    assert [i for i, v in enumerate(v0) if math.isnan(v)] == [10] and math.isnan(v1[10])
    assert t0 == t1 and t0[10] == pytest.approx(15.5 * MS)
    assert v0[9] == 10 and v0[11] == 21
    # Across binary frames: the next batch starts after another loss.
    send(range(35, 37))
    _, times, values, _ = decode(conn.take_frame() or b"")[2][0]
    assert math.isnan(values[0]) and times[0] == pytest.approx(32.5 * MS) and values[1:] == [35, 36]
    send(range(37, 40))  # none lost
    assert not any(math.isnan(v) for v in decode(conn.take_frame() or b"")[2][0][2])
    conn.close()


#: The first plot's drawn sub-paths of a channel, [[from, to] board time], and the width of
#: one decimation column [s] (0 when drawn sample to sample).
SEGMENTS = """(name) => {
  const p = window.jimiScope.plots[0], v = p.lastView, drawn = p.drawn.get(name);
  return [drawn.segments, drawn.columnS, v.t0, v.t1];
}"""
#: Trace pixels (the first colour, #4ea1ff) in the columns of the first plot's canvas
#: between board times a and b of its last view.
PIXELS_BETWEEN = """([a, b]) => {
  const p = window.jimiScope.plots[0], v = p.lastView, c = p.canvas;
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const w = c.width - 64, h = c.height - 18;
  const x0 = Math.ceil(64 + ((a - v.t0) / (v.t1 - v.t0)) * w);
  const x1 = Math.floor(64 + ((b - v.t0) / (v.t1 - v.t0)) * w);
  let n = 0;
  for (let row = 0; row < h; row++)
    for (let col = x0; col <= x1; col++) {
      const i = 4 * (row * c.width + col);
      if (Math.abs(d[i] - 78) + Math.abs(d[i + 1] - 161) + Math.abs(d[i + 2] - 255) < 60) n++;
    }
  return [n, x1 - x0 + 1];
}"""


#: Board times of every sample a ring holds but its gap markers (RING: the ring).
HELD_TIMES = """(() => {
  const r = RING, out = [];
  for (let i = r.first; i < r.n; i++) if (r.value(i) === r.value(i)) out.push(r.time(i));
  return out;
})()"""


def _largest_step(times: list[float]) -> tuple[float, float]:
    ordered = sorted(times)
    k = max(range(1, len(ordered)), key=lambda i: ordered[i] - ordered[i - 1])
    return ordered[k - 1], ordered[k]


def _check_broken(segments: list[list[float]], col_s: float, gap: tuple[float, float]) -> None:
    """No drawn sub-path spans the gap; one ends at its start and one begins at its end."""
    before, after = gap
    assert not any(a < before + col_s and b > after - col_s for a, b in segments), segments
    assert any(abs(b - before) <= col_s + 1e-6 for _, b in segments), (segments, gap)
    assert any(abs(a - after) <= col_s + 1e-6 for a, _ in segments), (segments, gap)


@needs_chromium
async def test_a_blackout_is_drawn_as_a_gap(tmp_path: Path) -> None:
    from playwright.async_api import async_playwright, expect

    with linked_console(tmp_path / "flash") as (server, _emu, link):
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"] and op.request("move", board="Bench")["ok"]
            here = op.board_state(lambda b: b["frame"]["armed"])["frame"]["values"]["position"]
            sine = op.request("command", board="Bench", mode="SINE_BOUNCE", position=here)
            assert sine["ok"], sine
        finally:
            op.close()
        # What the board's frames were, as a second scope connection received them.
        recorder = Recorder(server, ["Bench.position"])
        async with recorder, async_playwright() as pw:
            browser = await launch(pw)
            page = await browser.new_page(viewport={"width": 1500, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda err: errors.append(str(err)))
            await page.goto(f"{server.base_url}/scope?token={TOKEN}&channels=Bench.position")
            await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
            await page.select_option("#timebase", "200")  # a 2 s window: decimated
            ring = "s.rings.get('Bench.position')"
            # 3000 samples (3 s at the board's 1 kHz) either side of the gap, so the span drawn
            # below holds more samples than the plot has columns however long the gap is.
            await wait_scope(page, f"{ring}.n > 3000")
            link.blackout(True)
            await page.wait_for_timeout(400)
            link.blackout(False)
            n = await scope_value(page, f"{ring}.n")
            await wait_scope(page, f"{ring}.n > {n + 3000}", timeout=10000)
            await page.click("#pause")
            await page.evaluate(TWO_FRAMES)
            real = [t for t, v in recorder.values(0).items() if not math.isnan(v)]
            gap = _largest_step(real)
            assert 0.3 < gap[1] - gap[0] < 1.0, gap  # the blackout, as the board's times show
            # A span around the gap with 1.2 s of samples either side: a slow page can pause
            # with the gap already scrolled out of the live window (seen in a full run), and a
            # slow machine stretches the gap (0.76 s seen), which left too few samples in a
            # fixed 2 s span to be decimated.
            await page.evaluate(f"() => window.jimiScope.zoomTo({gap[0] - 1.2}, {gap[1] + 1.2})")
            await page.evaluate(TWO_FRAMES)
            segments, col_s, t0, t1 = await page.evaluate(SEGMENTS, "Bench.position")
            assert t0 < gap[0] < gap[1] < t1 and col_s > 0  # in view, in min/max columns
            _check_broken(segments, col_s, gap)
            # (A column sits within half a pixel of its time: a margin of three.)
            lit, width = await page.evaluate(
                PIXELS_BETWEEN, [gap[0] + 3 * col_s, gap[1] - 3 * col_s]
            )
            assert width > 20 and lit == 0, (lit, width)

            # Zoomed onto it, few samples per pixel: drawn sample to sample, still broken.
            await page.evaluate(f"() => window.jimiScope.zoomTo({gap[0] - 0.2}, {gap[1] + 0.2})")
            await page.evaluate(TWO_FRAMES)
            segments, col_s, *_ = await page.evaluate(SEGMENTS, "Bench.position")
            assert col_s == 0
            _check_broken(segments, 1e-9, gap)
            lit, width = await page.evaluate(PIXELS_BETWEEN, [gap[0] + 0.01, gap[1] - 0.01])
            assert width > 100 and lit == 0, (lit, width)

            # The page's own link drops: what it missed meanwhile is a gap too.
            await page.click("#pause")  # live again
            await expect(page.locator("#view-state")).to_have_text("live")
            await page.evaluate(
                "() => { window.oldWs = window.jimiScope.stream.ws; oldWs.close(); }"
            )
            await wait_scope(page, "s.stream.ws !== window.oldWs && s.stream.ws.readyState === 1")
            n = await scope_value(page, f"{ring}.n")
            await wait_scope(page, f"{ring}.n > {n + 300}")
            await page.click("#pause")
            await page.evaluate(TWO_FRAMES)
            held = set(await scope_value(page, HELD_TIMES.replace("RING", ring)))
            first, last = min(held), max(held)
            got = [t for t, v in recorder.values(0).items() if not math.isnan(v)]
            missed = [t for t in got if first < t < last and t not in held]
            assert missed, "the page missed nothing while its link was down"
            drop = (
                max(t for t in held if t < min(missed)),
                min(t for t in held if t > max(missed)),
            )
            assert drop[1] - drop[0] > 0.2, drop  # the page's reconnection wait
            segments, col_s, t0, t1 = await page.evaluate(SEGMENTS, "Bench.position")
            assert t0 < drop[0] and drop[1] < t1 and col_s > 0
            _check_broken(segments, col_s, drop)
            assert not errors, errors
            await browser.close()
