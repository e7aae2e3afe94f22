"""The console page in a real headless Chromium against a real uvicorn and the real emulator.

Skipped only when /usr/bin/chromium is missing (no browser is ever downloaded), and the
power bound when the emulator cannot run 3 s in 20 s without falling 50 ms behind (far beyond
a normal 2-core CI machine; lateness under that does not matter, see ``power_window``). Every
wait is bounded; the servers stop at the end of each test. Screenshots of each view go to
the ``artifacts`` folder.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.async_api import (
    Browser,
    FilePayload,
    Locator,
    Page,
    Route,
    expect,
)

from console.serve import ConsoleServer
from sim.server import EmulatorServer
from tests.browser import needs_chromium
from tests.console_harness import (
    TOKEN,
    WsClient,
    linked_console,
    running_console,
)
from tests.test_console_jog import fresh, wait_still
from tests.test_console_jog_browser import MOVED, long_watchdog, position, until

pytestmark = needs_chromium
PANEL = "#board-Bench"
#: How long a live value may take to change on a loaded machine (it takes ~40 ms when idle).
LIVE_MS = 10_000
ROOT = Path(__file__).resolve().parent.parent


async def probe(emu: EmulatorServer) -> dict[str, Any]:
    """`jimi probe HOST:PORT --json` in a subprocess against the emulated board's UDP port."""
    _, host, port = emu.endpoints[0]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "console.cli", "probe", f"{host}:{port}", "--json",
        "--seconds", "0.2", cwd=ROOT, env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout=60)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    assert proc.returncode == 0, err.decode()
    report: dict[str, Any] = json.loads(out)
    return report


def board_config(server: ConsoleServer) -> dict[str, int]:
    response = httpx.get(
        f"{server.base_url}/api/boards/Bench", params={"token": TOKEN, "fresh": "true"}, timeout=5
    )
    config: dict[str, int] = response.json()["config"]
    return config


async def open_console(browser: Browser, server: ConsoleServer, board: str = "Bench") -> Page:
    page = await browser.new_page(viewport={"width": 1500, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    await page.goto(server.url)
    await expect(page.locator("#link-state")).to_have_text("live", timeout=5000)
    await expect(page.locator(f"#board-{board} .board-name")).to_have_text(board)
    assert not errors, errors
    return page


#: Every power term and balance of the observer panel (console/observer.py's POWER_GROUPS).
TERMS = (
    "p_s", "p_r_res", "p_l_ind", "p_m", "p_r", "p_fr", "p_er", "p_el", "p_e",
    "p_fl", "p_g", "p_l", "p_ext", "total", "electrical", "rotor", "spring", "link",
)  # fmt: skip


async def sample_power(page: Page, seconds: float) -> list[dict[str, float]]:
    """P_s and the Total error as the page shows them, one sample per telemetry tick."""
    samples: list[dict[str, float]] = await page.evaluate(
        """(ms) => new Promise((done) => {
            const read = (key) => document.querySelector(
                `#board-Bench tr[data-term="${key}"] td.num`).textContent.replace(/,/g, "");
            const out = [];
            const table = document.querySelector("#board-Bench table.power");
            // A sample whenever the page redraws the numbers (each telemetry message).
            const watch = new MutationObserver(() => {
                const row = { p_s: Number(read("p_s")), total: Number(read("total")) };
                const last = out[out.length - 1];
                if (Number.isFinite(row.p_s) && Number.isFinite(row.total)
                    && (!last || last.p_s !== row.p_s || last.total !== row.total)) out.push(row);
            });
            watch.observe(table, { subtree: true, characterData: true, childList: true });
            setTimeout(() => { watch.disconnect(); done(out); }, ms);
        })""",
        seconds * 1000,
    )
    return samples


#: Page samples of the power bound: this many chunks free of emulator resyncs (3.2 s:
#: four periods of the 0.8 s sine when none is left out) ...
CLEAN_CHUNKS = 8
#: ... of this length [s] (half the sine's period) ...
CHUNK_S = 0.4
#: ... out of at most this many (20 s).
MAX_CHUNKS = 50


async def power_window(page: Page, emu: EmulatorServer) -> tuple[float, float, str]:
    """Mean |P_s| and mean |Total| [W] as the page shows them over ``CLEAN_CHUNKS`` chunks
    in which the emulator did not resync, and what the emulator did meanwhile.

    The observer runs on the boards' clock, which the emulator keeps one period per frame
    however late its host runs, so lateness alone changes nothing the page shows. A resync
    (the loop over 50 ms behind) does: the board's clock jumps while its physics does not,
    so its sine setpoint jumps and the motor takes a jolt no real board takes. Such a chunk
    and the next (the filter's transient) are left out, and counted in the message.
    """
    samples: list[dict[str, float]] = []
    clean = chunks = resynced = 0
    late_us: list[float] = []
    previous_resynced = False
    while clean < CLEAN_CHUNKS and chunks < MAX_CHUNKS:
        before = emu.stats()
        chunk = await sample_power(page, seconds=CHUNK_S)
        after = emu.stats()
        chunks += 1
        steps = after.steps - before.steps
        if steps > 0:
            late = after.late_mean_us * after.steps - before.late_mean_us * before.steps
            late_us.append(late / steps)
        now_resynced = after.overruns > before.overruns
        resynced += now_resynced
        if not (now_resynced or previous_resynced):
            samples += chunk
            clean += 1
        previous_resynced = now_resynced
    emulator = (
        f"{clean} clean of {chunks} chunks, {resynced} with resyncs, steps up to "
        f"{max(late_us, default=0):.0f} us late on average in a chunk"
    )
    if clean < CLEAN_CHUNKS:
        pytest.skip(f"the emulator could not run 3 s in 20 s without resyncing: {emulator}")
    assert len(samples) >= 20, (samples, emulator)
    mean_ps = sum(abs(s["p_s"]) for s in samples) / len(samples)
    mean_total = sum(abs(s["total"]) for s in samples) / len(samples)
    return mean_ps, mean_total, emulator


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
    with running_console(tmp_path / "flash") as (server, emu):
        page = await open_console(browser, server)
        status = page.locator(f"{PANEL} .status")

        # Live telemetry: the board's time stamp moves (polled: a loaded machine may be slow).
        first = await cell(page, "board_time_us").text_content()
        await expect(cell(page, "board_time_us")).not_to_have_text(first or "", timeout=LIVE_MS)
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
        # Another host on the network asks the board itself: `jimi probe` over UDP.
        probed = await probe(emu)
        assert probed["board"] == "Bench" and probed["config"]["pos_p_gain"] == 150_000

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
        await expect(cell(page, "position")).not_to_have_text(before or "", timeout=LIVE_MS)

        # Space is STOP: Emerg. Stop latches in the faults; Clear clears it.
        # MOVE still has the focus: Space must not click it again.
        estop = page.locator(f'{PANEL} li[data-fault="EMERGENCY_STOP"] .lamp')
        await page.keyboard.press("Space")
        # A loaded machine's console may read the ACK behind a backlog of telemetry.
        await expect(estop).to_have_text("1", timeout=LIVE_MS)
        await expect(page.locator(f"{PANEL} .chips")).not_to_contain_text("ARMED")
        await expect(page.locator("#notices")).to_contain_text(
            "STOP sent to Bench", timeout=LIVE_MS
        )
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
        await expect(second.locator("#notices")).to_contain_text(
            "STOP sent to Bench", timeout=LIVE_MS
        )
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
    with running_console(tmp_path / "flash") as (server, emu):
        # A watchdog long enough that a loaded machine (Chromium, emulator, console on a few
        # cores) does not disarm the board mid-test.
        setup = WsClient(server)
        # And the sine of `jimi power` (console/power_run.py): 3 rad of rotor at 1.25 Hz,
        # telemetry at 2 kHz, so that every group carries power and the bound means something.
        config = {**board_config(server), "watchdog_ms": 1000, "bcast_period": 1}
        config |= {"sine_amplitude": 300_000, "sine_period_ms": 800}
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
        await button(page, "Send mode").click()
        await expect(status).to_have_text("Mode sine bounce: ok")

        # The bars move: the supply bar's width changes between two looks.
        bar = observer.locator('tr[data-term="p_s"] .fill')
        widths = set()
        for _ in range(LIVE_MS // 100):  # 0.3 s when the machine is idle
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

        # Every term and balance shows a number, and the Total closes within step 3's bound
        # with the true parameters.
        for key in TERMS:
            await expect(observer.locator(f'tr[data-term="{key}"] td.num')).not_to_have_text("—")
        mean_ps, mean_total, emulator = await power_window(page, emu)
        assert mean_ps > 0.5, (mean_ps, emulator)  # the motor works: the bound means something
        print(f"truth: mean |Total| {mean_total:.4f} W of |P_s| {mean_ps:.4f} W; {emulator}")
        # On a loaded machine this once read 6 % (and up to 700x): the observer's period was
        # read from the emulator's host-clock stamps, which bunch up when it catches up; it
        # is the configured period now (console/observer.py, ObserverStage).
        assert mean_total < 0.02 * mean_ps, (mean_total, mean_ps, emulator)
        # A wrong belief does not close it: the panel's R_m (2.64 ohm for the true 1.2) alone.
        await button(page, "Revert").click()  # the editor back to the truth in use
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("1.2")
        await page.fill("#Bench-obs-r_m", "2.64")
        await button(page, "Apply").click()
        await expect(status).to_have_text("Apply observer parameters: ok")
        await page.wait_for_timeout(1000)  # the filter restarts with the new belief
        wrong_ps, wrong_total, emulator = await power_window(page, emu)
        print(f"R_m 2.64: mean |Total| {wrong_total:.4f} W of |P_s| {wrong_ps:.4f} W; {emulator}")
        assert wrong_total > 0.02 * wrong_ps, (wrong_total, wrong_ps, emulator)
        await page.close()


async def test_observer_joystick_mode_moves_only_while_the_deadman_is_held(
    browser: Browser, tmp_path: Path
) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        long_watchdog(server)
        page = await open_console(browser, server)
        watcher = WsClient(server)
        status = page.locator(f"{PANEL} .status")
        jog = page.locator("#jog-panel")
        await page.click("#take-control")
        # Not held yet: the console refuses the mode and nothing is aimed.
        await page.select_option(f"{PANEL} select.obs-mode", "joystick")
        await button(page, "Send mode").click()
        await expect(status).to_contain_text("refused NOT_ARMED")
        await button(page, "MOVE").click()
        await expect(page.locator(f"{PANEL} .chips")).to_contain_text("ARMED")
        await button(page, "Send mode").click()
        await expect(status).to_contain_text("Mode joystick: ok")
        await expect(jog.locator(".jog-status")).to_contain_text("drives Bench's output position")
        start = wait_still(watcher)

        # The arrow alone (no deadman) moves nothing.
        await page.keyboard.down("ArrowUp")
        time.sleep(0.3)
        assert fresh(watcher)["frame"]["values"]["target_pos"] == start
        # With the deadman (Shift) the output desired position rises, and the panel shows it.
        await page.keyboard.down("Shift")
        await expect(jog).to_have_attribute("data-state", "jogging")
        await until(lambda: position(watcher) > start + MOVED, "the actuator moves up")
        # Release the deadman (the arrow stays down): it stops where it is and holds.
        await page.keyboard.up("Shift")
        held = wait_still(watcher, timeout=3.0)
        assert held > start + MOVED
        await expect(jog).to_have_attribute("data-state", "idle")
        time.sleep(0.3)
        assert fresh(watcher)["frame"]["values"]["target_pos"] == held
        await page.keyboard.up("ArrowUp")
        shown = page.locator(f"{PANEL} section.observer output")
        await expect(shown).to_have_text(f"{held:,}", timeout=LIVE_MS)
        # Another Mode gives the stick back to every board.
        await page.select_option(f"{PANEL} select.obs-mode", "hold")
        await button(page, "Send mode").click()
        await expect(status).to_have_text("Mode hold: ok")
        await expect(jog.locator(".jog-status")).to_contain_text("every board")
        watcher.close()
        await page.close()


async def test_overcurrent_fault_shows_and_clears(
    browser: Browser, tmp_path: Path, artifacts: Path
) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        page = await open_console(browser, server)
        status = page.locator(f"{PANEL} .status")
        await page.click("#take-control")
        # Open loop at 30 % duty with a 0.5 A limit: the rotor draws about 0.8 A against
        # friction and the spring, above the 1.25 x 0.5 A trip for longer than 2 ms.
        await page.fill("#Bench-cfg-current_limit_ma", "500")
        await page.fill("#Bench-cfg-pwm_offset", "3000")
        await page.select_option("#Bench-cfg-input_mode", label="PWM")
        await button(page, "Send Config").click()
        await expect(status).to_have_text("Send Config: ok")
        overcurrent = page.locator(f'{PANEL} li[data-fault="OVERCURRENT"] .lamp')
        await expect(overcurrent).to_have_text("0")
        await button(page, "MOVE").click()
        await expect(overcurrent).to_have_text("1", timeout=LIVE_MS)
        await expect(overcurrent).to_have_class("lamp on")
        chips = page.locator(f"{PANEL} .chips")
        await expect(chips).to_contain_text("FAULT")
        await expect(chips).not_to_contain_text("ARMED")
        await page.eval_on_selector("#topbar", "el => { el.style.position = 'static'; }")
        await page.locator(PANEL).screenshot(path=str(artifacts / "overcurrent.png"))
        await button(page, "Clear").click()
        await expect(status).to_have_text("Clear faults: ok")
        await expect(overcurrent).to_have_text("0")
        await expect(chips).not_to_contain_text("FAULT")
        await page.close()


async def test_api_docs_work_offline(browser: Browser, tmp_path: Path, artifacts: Path) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        page = await browser.new_page(viewport={"width": 1300, "height": 1000})
        elsewhere: list[str] = []

        async def local_only(route: Route) -> None:
            # The console must work without the internet: any other host is refused here.
            if route.request.url.startswith(server.base_url):
                await route.continue_()
            else:
                elsewhere.append(route.request.url)
                await route.abort()

        await page.route("**/*", local_only)
        refused = await page.goto(f"{server.base_url}/docs")
        assert refused is not None and refused.status == 401
        await page.goto(f"{server.base_url}/docs?token={TOKEN}")
        operations = page.locator(".opblock-summary-path")
        await expect(operations.filter(has_text="/api/boards/{name}")).to_be_visible()
        for path in ("/api/schema", "/api/boards", "/api/flows", "/api/config/check"):
            await expect(operations.filter(has_text=path).first).to_be_visible()
        assert not elsewhere, elsewhere
        await page.screenshot(path=str(artifacts / "api-docs.png"), full_page=True)
        await page.close()


async def test_jimi_scenario_shows_knee_and_hip(
    browser: Browser, tmp_path: Path, artifacts: Path
) -> None:
    with running_console(tmp_path / "flash", scenario="jimi") as (server, _emu):
        setup = WsClient(server)  # watchdogs a loaded machine cannot starve (as above)
        assert setup.request("take_control")["ok"]
        for name in ("Knee", "Hip"):
            config = setup.request("request_config", board=name)["result"]["config"]
            reply = setup.request(
                "write_config", board=name, config={**config, "watchdog_ms": 1000}
            )
            assert reply["ok"], reply
        setup.close()
        page = await open_console(browser, server, "Knee")
        panels = {name: page.locator(f"#board-{name}") for name in ("Knee", "Hip")}
        for name, panel in panels.items():
            await expect(panel.locator(".board-name")).to_have_text(name)
            stamp = panel.locator('.telemetry-table tr[data-field="board_time_us"] td')
            first = await stamp.text_content()
            await expect(stamp).not_to_have_text(first or "", timeout=LIVE_MS)
            # The observer runs per actuator; there is no single-link truth on the leg.
            observer = panel.locator("section.observer")
            estimate = observer.locator('tr[data-estimate="q_l"] td.num')
            await expect(estimate).not_to_have_text("—", timeout=LIVE_MS)
            await expect(observer.locator(".model-note")).to_contain_text("single pendulum")
            await expect(panel.get_by_role("button", name="Use emulator truth")).to_be_hidden()
        await page.click("#take-control")
        for panel in panels.values():
            await panel.locator("button.move").click()
            await expect(panel.locator(".chips")).to_contain_text("ARMED")
        await page.eval_on_selector("#topbar", "el => { el.style.position = 'static'; }")
        await page.screenshot(path=str(artifacts / "jimi.png"), full_page=True)
        await page.click("#stop-all")
        # Acknowledged by both boards: on a loaded machine the console may read the ACKs
        # behind a backlog of two boards' telemetry (the STOP itself is not delayed).
        await expect(page.locator("#notices")).to_contain_text(
            "STOP sent to Knee, Hip", timeout=LIVE_MS
        )
        for panel in panels.values():
            lamp = panel.locator('li[data-fault="EMERGENCY_STOP"] .lamp')
            await expect(lamp).to_have_text("1", timeout=LIVE_MS)
            await expect(panel.locator(".chips")).not_to_contain_text("ARMED")
        await page.close()


async def test_offline_board_in_the_page(browser: Browser, tmp_path: Path, artifacts: Path) -> None:
    with linked_console(tmp_path / "flash") as (server, _emu, link):
        page = await open_console(browser, server)
        chips = page.locator(f"{PANEL} .chips")
        await expect(chips).not_to_contain_text("OFFLINE")
        link.blackout(True)
        await expect(chips).to_have_text("OFFLINE", timeout=LIVE_MS)
        await expect(page.locator("#notices")).to_contain_text("Bench is offline")
        await expect(page.locator(PANEL)).to_have_class("board card offline")
        await page.screenshot(path=str(artifacts / "offline.png"))
        link.blackout(False)
        await expect(chips).not_to_contain_text("OFFLINE", timeout=LIVE_MS)
        await expect(page.locator("#notices")).to_contain_text("Bench answers again")
        stamp = cell(page, "board_time_us")
        first = await stamp.text_content()
        await expect(stamp).not_to_have_text(first or "", timeout=LIVE_MS)
        await page.close()


async def test_observer_parameters_applied_in_the_page_survive_a_restart(
    browser: Browser, tmp_path: Path
) -> None:
    state = tmp_path / "state"
    with running_console(tmp_path / "flash", state_dir=state) as (server, _emu):
        page = await open_console(browser, server)
        await page.click("#take-control")
        await page.fill("#Bench-obs-r_m", "1.75")
        await button(page, "Apply").click()
        await expect(page.locator(f"{PANEL} .status")).to_have_text("Apply observer parameters: ok")
        await page.close()
    with running_console(tmp_path / "flash", state_dir=state) as (server, _emu):
        page = await open_console(browser, server)  # a new console, a new token
        await expect(page.locator("#Bench-obs-r_m")).to_have_value("1.75")
        await expect(page.locator("#Bench-obs-k_e")).to_have_value("10000")  # the rest kept
        await page.close()
