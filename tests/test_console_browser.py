"""The console page in a real headless Chromium against a real uvicorn and the real emulator.

Skipped only when /usr/bin/chromium is missing (no browser is ever downloaded). Every wait
is bounded; the servers stop at the end of each test.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from playwright.async_api import Browser, FilePayload, Locator, Page, async_playwright, expect

from console.serve import ConsoleServer
from tests.console_harness import TOKEN, WsClient, running_console

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="needs Chromium at /usr/bin/chromium (apt-get install chromium)"
)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
PANEL = "#board-Bench"


@pytest.fixture
async def browser() -> AsyncIterator[Browser]:
    async with async_playwright() as pw:
        chromium = await pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield chromium
        await chromium.close()


def board_config(server: ConsoleServer) -> dict[str, int]:
    response = httpx.get(
        f"{server.base_url}/api/boards/Bench", params={"token": TOKEN, "fresh": "true"}, timeout=5
    )
    config: dict[str, int] = response.json()["config"]
    return config


async def open_console(browser: Browser, server: ConsoleServer) -> Page:
    page = await browser.new_page(viewport={"width": 1500, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    await page.goto(server.url)
    await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
    await expect(page.locator(f"{PANEL} .board-name")).to_have_text("Bench")
    assert not errors, errors
    return page


def button(page: Page, name: str) -> Locator:
    return page.locator(PANEL).get_by_role("button", name=name, exact=True)


async def upload(page: Page, name: str, content: bytes) -> None:
    """Choose a file in the panel's Load Config dialog."""
    payload = FilePayload(name=name, mimeType="application/json", buffer=content)
    await page.set_input_files(f"{PANEL} section.config input[type=file]", files=[payload])


def cell(page: Page, field: str) -> Locator:
    return page.locator(f'{PANEL} .telemetry-table tr[data-field="{field}"] td')


async def test_operator_session_in_the_page(
    browser: Browser, tmp_path: Path, artifacts: Path
) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        page = await open_console(browser, server)
        status = page.locator(f"{PANEL} .status")

        # Live telemetry: the board's time stamp moves between two looks.
        first = await cell(page, "board_time_us").text_content()
        await page.wait_for_timeout(200)
        assert await cell(page, "board_time_us").text_content() != first
        await expect(page.locator(f"{PANEL} .counters")).to_contain_text("Telemetry [Hz]")

        # A viewer cannot move; taking control enables MOVE.
        move = page.locator(f"{PANEL} button.move")
        await expect(move).to_be_disabled()
        await page.click("#take-control")
        await expect(move).to_be_enabled()

        # Edit a gain, Send Config, scribble, Request Cfg: the board's value comes back.
        gain = page.locator("#Bench-cfg-pos_p_gain")
        await gain.fill("150,000")
        await button(page, "Send Config").click()
        await expect(status).to_have_text("Send Config: ok")
        assert board_config(server)["pos_p_gain"] == 150_000
        await gain.fill("1")
        await button(page, "Request Cfg").click()
        await expect(gain).to_have_value("150000")

        # Out of range: refused in the page, nothing sent.
        await gain.fill("200000000")
        await expect(gain).to_have_class("edited invalid")
        await button(page, "Send Config").click()
        await expect(status).to_contain_text("not sent")
        await expect(status).to_contain_text("outside 0 … 100,000,000")
        assert board_config(server)["pos_p_gain"] == 150_000

        # Display Config: the diff of board and editor.
        await gain.fill("160000")
        await button(page, "Display Config").click()
        diff_row = page.locator(f'{PANEL} .config-diff tr[data-field="pos_p_gain"]')
        await expect(diff_row).to_have_class("differs")
        await expect(diff_row).to_contain_text("150,000")

        # Save Config downloads the edited values; a bad file is refused and changes nothing.
        async with page.expect_download() as download_info:
            await button(page, "Save Config").click()
        saved = json.loads(Path(await (await download_info.value).path()).read_text())
        assert saved["format"] == "jimi-board-config" and saved["config"]["pos_p_gain"] == 160_000
        bad = json.dumps({**saved, "config": {**saved["config"], "stall_ms": 1}}).encode()
        await upload(page, "bad.json", bad)
        await expect(status).to_contain_text("OUT_OF_RANGE, field stall_ms")
        await expect(page.locator("#Bench-cfg-stall_ms")).to_have_value("500")
        good = json.dumps({**saved, "config": {**saved["config"], "sine_period_ms": 700}}).encode()
        await upload(page, "good.json", good)
        await expect(page.locator("#Bench-cfg-sine_period_ms")).to_have_value("700")

        # Sine bounce, MOVE: the rotor position moves.
        await page.select_option("#Bench-cfg-input_mode", label="Sine Bounce")
        await button(page, "Send Config").click()
        await expect(status).to_have_text("Send Config: ok")
        await move.click()
        await expect(page.locator(f"{PANEL} .chips")).to_contain_text("ARMED")
        before = await cell(page, "position").text_content()
        await page.wait_for_timeout(250)
        assert await cell(page, "position").text_content() != before

        # Space is STOP: Emerg. Stop latches in the faults; Clear clears it.
        # MOVE still has the focus: Space must not click it again.
        estop = page.locator(f'{PANEL} li[data-fault="EMERGENCY_STOP"] .lamp')
        await page.keyboard.press("Space")
        await expect(estop).to_have_text("1")
        await expect(page.locator(f"{PANEL} .chips")).not_to_contain_text("ARMED")
        await expect(page.locator("#notices")).to_contain_text("STOP sent to Bench")
        await page.wait_for_timeout(100)
        await expect(status).to_have_text("MOVE: ok")
        await button(page, "Clear").click()
        await expect(estop).to_have_text("0")

        # The flows panel lists the board's flows with their rates.
        await expect(
            page.locator('#flows-table tr[data-flow="Bench.joint_angle_rad"]')
        ).to_be_visible()
        await page.screenshot(path=str(artifacts / "console.png"), full_page=True)
        await page.close()


async def test_takeover_tells_the_previous_operator(browser: Browser, tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        first = await open_console(browser, server)
        await first.click("#take-control")
        await expect(first.locator("#release-control")).to_be_visible()
        context = await browser.new_context()  # another browser: its own cookie jar
        second = await context.new_page()
        await second.goto(server.url)
        take = second.locator("#take-control")
        await expect(take).to_contain_text("Take over from")
        # A viewer's STOP is always allowed.
        await second.click("#stop-all")
        await expect(second.locator("#notices")).to_contain_text("STOP sent to Bench")
        await take.click()
        await expect(first.locator("#notices")).to_contain_text("you lost control: taken over")
        await expect(first.locator(f"{PANEL} button.move")).to_be_disabled()
        await expect(second.locator(f"{PANEL} button.move")).to_be_enabled()
        await context.close()
        # Without the token the page is refused with a reason.
        bare = await browser.new_context()
        refused = await (await bare.new_page()).goto(server.base_url + "/")
        assert refused is not None and refused.status == 401
        await bare.close()


async def test_observer_panel_is_live(browser: Browser, tmp_path: Path, artifacts: Path) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        # A watchdog long enough that a loaded machine (Chromium, emulator, console on a few
        # cores) does not disarm the board mid-test.
        setup = WsClient(server)
        config = {**board_config(server), "watchdog_ms": 1000}
        assert setup.request("take_control")["ok"]
        assert setup.request("write_config", board="Bench", config=config)["ok"]
        setup.close()
        page = await open_console(browser, server)
        observer = page.locator(f"{PANEL} section.observer")
        status = page.locator(f"{PANEL} .status")
        # The belief arrives: the panel's defaults, editable.
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("2.64")
        await expect(observer.locator('tr[data-estimate="v_s"] td.num')).not_to_have_text("—")
        await expect(observer.locator(".estimates")).to_contain_text("rad/s")

        # Operator: the emulator's truth, MOVE, sine bounce from the Mode.
        await page.click("#take-control")
        await button(page, "Use emulator truth").click()
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("1.2")
        await button(page, "MOVE").click()
        await expect(page.locator(f"{PANEL} .chips")).to_contain_text("ARMED")
        await page.select_option(f"{PANEL} select.obs-mode", "sine_bounce")
        await expect(
            page.locator(f"{PANEL} select.obs-mode option[value=joystick]")
        ).to_be_disabled()
        await button(page, "Send mode").click()
        await expect(status).to_have_text("Mode sine bounce: ok")

        # The bars move: the supply bar's width changes between two looks.
        bar = observer.locator('tr[data-term="p_s"] .fill')
        widths = set()
        for _ in range(30):  # at most 3 s on a loaded machine; 0.3 s when it is not
            widths.add(await bar.evaluate("el => el.style.width"))
            if len(widths) > 2:
                break
            await page.wait_for_timeout(100)
        assert len(widths) > 2, widths
        await expect(observer.locator('tr[data-term="total"] td.num')).not_to_have_text("—")

        # A bad parameter is refused by the console naming the field; nothing changes.
        await page.fill("#Bench-obs-k_e", "-5")
        await button(page, "Apply").click()
        await expect(status).to_contain_text("field k_e")
        await expect(page.locator("#Bench-obs-k_e")).to_have_class("edited invalid")
        await expect(page.locator(f'{PANEL} li[data-fault="WATCHDOG"] .lamp')).to_have_text("0")

        # Save Cfg downloads the editor; Load Cfg refuses a bad file and fills a good one.
        await page.fill("#Bench-obs-k_e", "30820")
        async with page.expect_download() as download_info:
            await button(page, "Save Cfg").click()
        saved = json.loads(Path(await (await download_info.value).path()).read_text())
        assert saved["format"] == "jimi-observer-params" and saved["params"]["r_m"] == 1.2
        files = f"{PANEL} section.observer input[type=file]"
        bad = json.dumps({"r_m": 2.0, "spring": 1}).encode()
        await page.set_input_files(
            files, files=[FilePayload(name="bad.json", mimeType="application/json", buffer=bad)]
        )
        await expect(status).to_contain_text("unknown parameter(s) spring")
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("1.2")
        good = json.dumps({**saved, "params": {**saved["params"], "r_m": 2.0}}).encode()
        await page.set_input_files(
            files, files=[FilePayload(name="good.json", mimeType="application/json", buffer=good)]
        )
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("2")
        # The sticky top bar would cover the panel's first rows in an element screenshot.
        await page.eval_on_selector("#topbar", "el => { el.style.position = 'static'; }")
        await observer.screenshot(path=str(artifacts / "observer.png"))
        await page.close()
