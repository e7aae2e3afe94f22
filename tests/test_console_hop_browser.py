"""The hop panel in a real headless Chromium: start a run on the boom from the page, see the
plots draw (data counts and non-empty canvases), stop it from the page, read the report.

The boards are watched through a second websocket session: after Stop both are disarmed.
Skipped only without /usr/bin/chromium.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.async_api import Browser, Page, expect
from playwright.async_api import TimeoutError as PlaywrightTimeout

from console.serve import ConsoleServer
from tests.browser import needs_chromium
from tests.console_harness import WsClient
from tests.test_console_hop import hop_console

pytestmark = needs_chromium
#: Distinct colours a drawn chart shows beyond its background (the traces, axes and text).
DRAWN_PIXELS = 200


@pytest.fixture
def console(tmp_path: Path) -> Iterator[ConsoleServer]:
    with hop_console(tmp_path / "flash") as (server, _emu):
        yield server


#: Counts the pixels of a canvas that differ from its background colour.
_INKED = """(canvas) => {
  const ctx = canvas.getContext("2d");
  const data = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  let n = 0;
  for (let i = 0; i < data.length; i += 4) {
    if (data[i] !== 0x12 || data[i + 1] !== 0x16 || data[i + 2] !== 0x1b) n++;
  }
  return n;
}"""


#: Wraps the panel's showReport to count the reports it shows (in ``jimiHop.reports``).
_COUNT_REPORTS = """() => {
  const panel = window.jimiHop;
  const show = panel.showReport.bind(panel);
  panel.reports = 0;
  panel.showReport = (report, reason) => { panel.reports++; show(report, reason); };
}"""
#: A running hop that has drawn its first sample.
_RUNNING = "window.jimiHop.running && window.jimiHop.counts().height >= 1"
#: A running hop whose plots hold the samples the test checks after Stop.
_PLOTTED = (
    "window.jimiHop.running && ((c) => c.grf >= 3 && c.forward >= 2 && c.height >= 1)"
    "(window.jimiHop.counts())"
)


#: What the panel holds, for a failure's message.
_STATE = """() => ({
  running: window.jimiHop.running, counts: window.jimiHop.counts(),
  reports: window.jimiHop.reports,
  caption: document.querySelector("#hop-panel .hop-report caption")?.textContent ?? null,
  notices: document.querySelector("#notices")?.textContent ?? null,
})"""


#: The first three charts (GRF, CoM height, CoM forward) each have more inked pixels
#: than ``DRAWN_PIXELS``.
_DRAWN = (
    "[...document.querySelectorAll('#hop-panel canvas')].slice(0, 3)"
    f".every((c) => ({_INKED})(c) > {DRAWN_PIXELS})"
)


async def _until(page: Page, condition: str, timeout_ms: float) -> None:
    """Wait until ``condition`` holds in the page; fail with the panel's state if it does not."""
    try:
        await page.wait_for_function(condition, timeout=timeout_ms)
    except PlaywrightTimeout:
        state = await page.evaluate(_STATE)
        pytest.fail(f"not within {timeout_ms / 1000:.0f} s: {condition}; the panel: {state}")


async def test_hop_from_the_page(browser: Browser, console: ConsoleServer, artifacts: Path) -> None:
    page = await browser.new_page(viewport={"width": 1500, "height": 1400})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    await page.goto(console.url)
    await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
    panel = page.locator("#hop-panel")
    await expect(panel).to_be_visible()
    start = panel.get_by_role("button", name="Start hop")
    await expect(start).to_be_disabled()  # a viewer cannot start
    await page.click("#take-control")
    await expect(start).to_be_enabled()
    await panel.locator("input[name=seconds]").fill("30")
    caption = panel.locator(".hop-report caption")
    # Reports are counted as the panel shows them, so that a run's end is told from the
    # previous run's report still on the page.
    await page.evaluate(_COUNT_REPORTS)
    # In one interpreter with the emulator, a loaded machine may not keep the hop up for long
    # (the panel then ends the run itself and the page's Stop comes too late): up to four
    # runs, until one has drawn the plots and one was stopped by the page (often the same).
    canvases = panel.locator("canvas")
    assert await canvases.count() == 4
    plotted = stopped = False
    runs = 0
    while runs < 4 and not (plotted and stopped):
        runs += 1
        await expect(start).to_be_enabled(timeout=15_000)
        reports = await page.evaluate("window.jimiHop.reports")
        await start.click()
        # Stop once the plots hold what is checked below (however slowly a loaded machine
        # draws them; once a run has shown them, as soon as this one runs), or go on when
        # the run ended by itself first.
        ready = _RUNNING if plotted else _PLOTTED
        await _until(page, f"({ready}) || window.jimiHop.reports > {reports}", 30_000)
        stop = panel.get_by_role("button", name="Stop hop")
        # Checked and clicked in one step in the page: a run that ends itself between a
        # separate check and click would leave the click waiting on a disabled button.
        await stop.evaluate("(b) => { if (!b.disabled) b.click(); }")
        await _until(page, f"window.jimiHop.reports > {reports}", 15_000)
        await expect(panel.locator(".hop-state")).to_have_text("idle")
        await expect(panel.locator(".hop-report tr[data-key=fell]")).to_be_visible()
        # The run's plots stay on the page until the next start.
        counts = await page.evaluate("window.jimiHop.counts()")
        if counts["grf"] >= 3 and counts["forward"] >= 2:
            # GRF, CoM height, CoM forward draw traces (energy needs whole hops), at the
            # panel's next redraw (every 50 ms, later on a loaded machine).
            await _until(page, _DRAWN, 5_000)
            plotted = True
        stopped = stopped or "stopped by" in await caption.inner_text()
    assert stopped, f"{runs} runs ended by themselves"
    assert plotted, f"no run of {runs} drew 3 GRF and 2 forward samples: {counts}"
    watcher = WsClient(console)
    for board in ("Knee", "Hip"):
        state = watcher.board_state(lambda s: not s["frame"]["armed"], board=board, timeout=5)
        assert not state["holding"]
    watcher.close()
    await panel.screenshot(path=str(artifacts / "hop.png"))
    assert not errors, errors
    await page.close()
