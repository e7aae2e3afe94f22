"""Jogging from the page in a real headless Chromium: keys and the on-screen stick move the
emulated leg, and releasing the deadman, blurring the page or closing it stops it.

The board itself is watched through a second websocket session (its telemetry: ``position``
where the rotor is, ``target_pos`` the setpoint it follows). "Stopped" means the board's
setpoint does not change for 0.4 s, reached within 3 s of the release (the release goes out
at once; the bound is for a loaded machine). Skipped only without /usr/bin/chromium.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import httpx
from playwright.async_api import Browser, BrowserContext, Page, expect

from console.serve import ConsoleServer
from tests.browser import needs_chromium
from tests.console_harness import TOKEN, WsClient, running_console
from tests.test_console_jog import fresh, wait_still

pytestmark = needs_chromium
PANEL = "#board-Bench"
#: Movement that counts as "the leg moved" [counts] (0.1 rad at the rotor).
MOVED = 10_000


def long_watchdog(server: ConsoleServer) -> None:
    """The longest board watchdog, so a loaded machine never disarms the bench mid-test."""
    config = httpx.get(
        f"{server.base_url}/api/boards/Bench", params={"token": TOKEN, "fresh": "true"}, timeout=5
    ).json()["config"]
    setup = WsClient(server)
    assert setup.request("take_control")["ok"]
    assert setup.request("write_config", board="Bench", config={**config, "watchdog_ms": 10_000})[
        "ok"
    ]
    setup.close()


async def armed_page(browser: Browser | BrowserContext, server: ConsoleServer) -> Page:
    """The console page, in control, the bench armed, the jog panel ready."""
    if isinstance(browser, BrowserContext):
        page = await browser.new_page()
        await page.set_viewport_size({"width": 1500, "height": 1000})
    else:
        page = await browser.new_page(viewport={"width": 1500, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    await page.goto(server.url)
    await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
    await expect(page.locator("#jog-panel")).to_be_visible()
    await page.click("#take-control")
    await page.locator(PANEL).get_by_role("button", name="MOVE", exact=True).click()
    await expect(page.locator(f"{PANEL} .chips")).to_contain_text("ARMED")
    assert not errors, errors
    return page


async def until(check: Callable[[], bool], what: str, timeout: float = 5.0) -> None:
    """Poll ``check`` (each call reads fresh telemetry) until true; fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
    raise AssertionError(f"not within {timeout} s: {what}")


def position(watcher: WsClient) -> int:
    value: int = fresh(watcher)["frame"]["values"]["position"]
    return value


async def test_keys_jog_and_release_or_blur_stops(browser: Browser, tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        long_watchdog(server)
        page = await armed_page(browser, server)
        watcher = WsClient(server)
        jog = page.locator("#jog-panel")
        start = wait_still(watcher)

        # Shift is the deadman; ← lowers the first board's position.
        await page.keyboard.down("Shift")
        await page.keyboard.down("ArrowLeft")
        await expect(jog).to_have_attribute("data-state", "jogging")
        await until(lambda: position(watcher) < start - MOVED, "the leg moves down")
        # Let go of the deadman only (the arrow stays down): the leg stops and holds.
        await page.keyboard.up("Shift")
        held = wait_still(watcher, timeout=3.0)
        assert held < start - MOVED
        await expect(jog).to_have_attribute("data-state", "idle")
        await page.keyboard.up("ArrowLeft")

        # Again, then the page loses focus with both keys still down: it stops, and a key
        # pressed afterwards does not resume it (the deadman must be pressed again).
        await page.keyboard.down("Shift")
        await page.keyboard.down("ArrowLeft")
        await until(lambda: position(watcher) < held - MOVED, "the leg moves down again")
        await page.evaluate("window.dispatchEvent(new Event('blur'))")
        blurred = wait_still(watcher, timeout=3.0)
        await expect(jog.locator(".jog-status")).to_contain_text("lost focus")
        await page.keyboard.up("ArrowLeft")
        await page.keyboard.down("ArrowLeft")
        time.sleep(0.3)
        assert fresh(watcher)["frame"]["values"]["target_pos"] == blurred
        await page.keyboard.up("ArrowLeft")
        await page.keyboard.up("Shift")
        watcher.close()
        await page.close()


async def test_stick_jogs_and_closing_the_page_stops(
    browser: Browser, tmp_path: Path, artifacts: Path
) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        long_watchdog(server)
        page = await armed_page(browser, server)
        watcher = WsClient(server)
        start = wait_still(watcher)
        stick = page.locator("#jog-panel .jog-stick")
        await stick.scroll_into_view_if_needed()
        box = await stick.bounding_box()
        assert box is not None
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

        # Hold the stick and push it right: the first board's position rises.
        await page.mouse.move(cx, cy)
        await page.mouse.down()
        await page.mouse.move(cx + box["width"] * 0.4, cy, steps=4)
        await until(lambda: position(watcher) > start + MOVED, "the leg moves up")
        await page.screenshot(path=str(artifacts / "jog.png"), full_page=True)
        await page.mouse.up()
        held = wait_still(watcher, timeout=3.0)
        assert held > start + MOVED

        # Push it left and close the page mid-jog: the console ends the lease itself.
        await page.mouse.move(cx, cy)
        await page.mouse.down()
        await page.mouse.move(cx - box["width"] * 0.4, cy, steps=4)
        await until(lambda: position(watcher) < held - MOVED, "the leg moves down")
        await page.close()
        closed = wait_still(watcher, timeout=3.0)
        last_cmd = fresh(watcher)["frame"]["values"]["last_cmd_seq"]
        time.sleep(0.3)
        state = fresh(watcher)
        assert state["frame"]["armed"]
        assert state["frame"]["values"]["target_pos"] == closed
        assert state["frame"]["values"]["last_cmd_seq"] == last_cmd
        watcher.close()


#: A gamepad the page's Gamepad API sees (the browser's own has no pad in a headless run).
FAKE_PAD = """
window.fakePad = { connected: true, axes: [0, 0, 0, 0],
  buttons: Array.from({ length: 16 }, () => ({ pressed: false, value: 0 })) };
navigator.getGamepads = () => [window.fakePad];
"""


async def test_gamepad_jogs_with_its_shoulder_and_hiding_the_page_stops(
    browser: Browser, tmp_path: Path
) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        long_watchdog(server)
        context = await browser.new_context()
        await context.add_init_script(FAKE_PAD)
        page = await armed_page(context, server)
        watcher = WsClient(server)
        start = wait_still(watcher)

        # The stick alone does nothing; with the shoulder button held it jogs.
        await page.evaluate("window.fakePad.axes[0] = 0.8")
        time.sleep(0.3)
        assert fresh(watcher)["frame"]["values"]["target_pos"] == start
        await page.evaluate("window.fakePad.buttons[4].pressed = true")
        await until(lambda: position(watcher) > start + MOVED, "the leg moves up")
        await page.evaluate("window.fakePad.buttons[4].pressed = false")
        held = wait_still(watcher, timeout=3.0)

        # Jogging down, the page is hidden: it stops, and with the button still held it
        # does not start again, even when the page is shown again.
        await page.evaluate(
            "window.fakePad.axes[0] = -0.8; window.fakePad.buttons[5].pressed = true"
        )
        await until(lambda: position(watcher) < held - MOVED, "the leg moves down")
        await page.evaluate(
            """() => {
              const state = (value) =>
                Object.defineProperty(document, 'visibilityState', { value, configurable: true });
              state('hidden');
              document.dispatchEvent(new Event('visibilitychange'));
              state('visible');
            }"""
        )
        hidden = wait_still(watcher, timeout=3.0)
        await expect(page.locator("#jog-panel .jog-status")).to_contain_text("hidden")
        time.sleep(0.3)
        assert fresh(watcher)["frame"]["values"]["target_pos"] == hidden
        # Let go and press again: a new lease jogs.
        await page.evaluate("window.fakePad.buttons[5].pressed = false")
        await expect(page.locator("#jog-panel")).to_have_attribute("data-state", "idle")
        # The panel polls the pad every 20 ms: press again only once it saw the release
        # (the state was already idle, so that alone does not say so).
        await page.wait_for_function("() => !window.jimiJog.dead")
        await page.evaluate("window.fakePad.buttons[5].pressed = true")
        await until(lambda: position(watcher) < hidden - MOVED, "a fresh press jogs again")
        await page.evaluate("window.fakePad.buttons[5].pressed = false")
        wait_still(watcher, timeout=3.0)
        watcher.close()
        await context.close()
