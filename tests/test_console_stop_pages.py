"""The emergency STOP on the pages of their own (the scope, the twin) in a real Chromium.

A viewer that does not hold control presses the page's STOP (its key, then its button)
while another client operates; the boards are read back from the emulator itself and by a
`jimi probe` of the board over UDP, not from the console's own state.
"""

from __future__ import annotations

import time
from pathlib import Path

from playwright.async_api import Page, async_playwright, expect

from console.cli import probe
from sim.server import EmulatorServer
from tests.browser import launch, needs_chromium
from tests.console_harness import TOKEN, WsClient, running_console

pytestmark = needs_chromium


def arm(op: WsClient, emu: EmulatorServer, boards: list[str]) -> None:
    """Clear faults and MOVE ``boards`` as the operator; wait until the emulator has them armed."""
    for name in boards:
        assert op.request("clear_faults", board=name)["ok"]
        reply = op.request("move", board=name)
        assert reply["ok"], reply
    deadline = time.monotonic() + 5
    while not all(emu.firmware(n).armed for n in boards):
        assert time.monotonic() < deadline, "the boards did not arm"
        time.sleep(0.02)


def long_watchdogs(op: WsClient, boards: list[str]) -> None:
    """Watchdogs a loaded machine cannot starve: only STOP may disarm a board here."""
    for name in boards:
        config = op.request("request_config", board=name)["result"]["config"]
        reply = op.request("write_config", board=name, config={**config, "watchdog_ms": 10_000})
        assert reply["ok"], reply


async def assert_stopped(emu: EmulatorServer, boards: list[str]) -> None:
    """Every board disarmed with Emerg. Stop latched, as the emulator and a probe see it."""
    deadline = time.monotonic() + 5
    while any(emu.firmware(n).armed for n in boards):
        assert time.monotonic() < deadline, "a board is still armed after STOP"
        time.sleep(0.02)
    for name, host, port in emu.endpoints:
        if name in boards:
            report = await probe(host, port, 0.1)
            assert report["board"] == name
            assert "EMERGENCY_STOP" in report["last_frame"]["telemetry"]["fault_names"], report


async def press_stop(page: Page, op: WsClient, emu: EmulatorServer, boards: list[str]) -> None:
    """Space, then (boards armed again) a click of the button: each stops every board."""
    await expect(page.locator("#stop-all")).to_have_attribute("data-link", "open", timeout=10_000)
    for how in ("key", "click"):
        arm(op, emu, boards)
        if how == "key":
            await page.keyboard.press("Space")
        else:
            await page.click("#stop-all")
        await expect(page.locator("#stop-status")).to_contain_text(
            f"STOP sent to {', '.join(boards)}", timeout=10_000
        )
        await assert_stopped(emu, boards)
        await page.locator("#stop-status").evaluate("el => { el.textContent = ''; }")


async def test_the_scope_page_stops_every_board(tmp_path: Path, artifacts: Path) -> None:
    with running_console(tmp_path / "flash") as (server, emu):
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"]
            long_watchdogs(op, ["Bench"])
            async with async_playwright() as pw:
                browser = await launch(pw)
                page = await browser.new_page(viewport={"width": 1500, "height": 900})
                errors: list[str] = []
                page.on("pageerror", lambda err: errors.append(str(err)))
                await page.goto(f"{server.base_url}/scope?token={TOKEN}")
                await expect(page.locator("#link-state")).to_have_text("live", timeout=10_000)
                await expect(page.locator("#stop-all")).to_be_visible()
                await press_stop(page, op, emu, ["Bench"])
                # The viewer's STOP took nothing from the operator.
                assert op.request("ping")["ok"]
                await page.screenshot(path=str(artifacts / "scope-stop.png"))
                assert not errors, errors
                await browser.close()
        finally:
            op.close()


async def test_the_twin_page_stops_every_board(tmp_path: Path, artifacts: Path) -> None:
    with running_console(tmp_path / "flash", scenario="stand", twin_mount="stand") as (
        server,
        emu,
    ):
        boards = ["Knee", "Hip"]
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"]
            long_watchdogs(op, boards)
            async with async_playwright() as pw:
                browser = await launch(pw)
                page = await browser.new_page(viewport={"width": 1200, "height": 900})
                errors: list[str] = []
                page.on("pageerror", lambda err: errors.append(str(err)))
                # The main page sets the token cookie the twin's page and sockets then use;
                # inside its frame the twin shows no second STOP (the page has one).
                await page.goto(server.url)
                frame = page.frame_locator("#twin-frame")
                await expect(frame.get_by_text("Connected", exact=True)).to_be_visible(
                    timeout=30_000
                )
                await expect(frame.locator("#stop-all")).to_have_count(0)
                await page.goto(f"{server.base_url}/twin/")
                await expect(page.get_by_text("Connected", exact=True)).to_be_visible(
                    timeout=30_000
                )
                await expect(page.locator("#stop-all")).to_be_visible()
                await press_stop(page, op, emu, boards)
                await page.screenshot(path=str(artifacts / "twin-stop.png"), timeout=60_000)
                assert not errors, errors
                await browser.close()
        finally:
            op.close()
