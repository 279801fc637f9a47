"""The operator page in a real browser, on a running simulator loop.

Headless Chromium from Debian, driven by Playwright (playwright-python with the system browser,
no browser download), opens the page the daemon serves from its own event loop
(aiohttp on 127.0.0.1, or on 0.0.0.0 with a token), sees the live image and the phase change,
and presses the buttons: Veto during the confirmation window (the arm never moves), OK then
Stop during the motion (the firmware emulator, driven by the real pymycobot over a pty,
receives the stop within 200 ms of the click), Pause and Resume. Nothing is mocked.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import httpx
import pytest
from playwright.async_api import Page, async_playwright
from typer.testing import CliRunner

from assistd.arms.sim import SimArm
from assistd.cli import app
from assistd.loop.pipeline import Pipeline
from assistd.session.reader import SessionReader
from assistd.sim.firmware import Cmd
from assistd.types import Decision, DecisionStatus
from assistd.ui.server import add_operator_page
from tests.browser import CHROMIUM_FLAGS, require_chromium
from tests.loop_helpers import (
    MOTION_COMMANDS,
    SOLVABLE_FIRST,
    Injector,
    assert_stopped_since,
    run_loop,
    sim_arm,
    until,
    write_loop_config,
)

STOP_WITHIN_S = 0.2
TOKEN = "page-token-7f3a9c"


@pytest.fixture(scope="module")
def chromium() -> str:
    return require_chromium()


def ui_config(tmp_path: Path, listen: str) -> Path:
    return write_loop_config(
        tmp_path,
        planner='kind = "rules"\nconfirm = "ui"\nconfirm_timeout_s = 60',
        scenario=SOLVABLE_FIRST,
        person_wait_s=60.0,
        extra=f'[ui]\nlisten = "{listen}"\nimage_fps = 5',
    )


@asynccontextmanager
async def browser_page(chromium: str) -> AsyncIterator[Page]:
    async with async_playwright() as playwright:
        browser = await playwright.chromium.launch(
            executable_path=chromium, args=list(CHROMIUM_FLAGS)
        )
        try:
            page = await browser.new_page(viewport={"width": 1100, "height": 900})
            yield page
        finally:
            await browser.close()


async def page_url(pipeline: Pipeline) -> str:
    await until(lambda: pipeline.state.ui_url is not None, "the operator page listening", 30)
    url = pipeline.state.ui_url
    assert url is not None
    return url.replace("0.0.0.0", "127.0.0.1")


async def sees_the_loop_live(page: Page) -> None:
    """The live image is replaced as frames arrive, and the phase is shown."""
    sources: set[str] = set()
    deadline = time.monotonic() + 30
    while len(sources) < 3:
        assert time.monotonic() < deadline, f"the live image changed only {len(sources)} times"
        src = await page.get_attribute("#live", "src")
        if src and src.startswith("blob:"):
            sources.add(src)
        await asyncio.sleep(0.1)
    assert await page.evaluate("document.getElementById('live').naturalWidth") > 0
    assert (await page.text_content("#phase") or "") not in ("", "…")
    numbers = {await page.text_content("#frame-number")}
    await asyncio.sleep(0.6)
    numbers.add(await page.text_content("#frame-number"))
    assert len(numbers) == 2, f"the frame number did not move: {numbers}"


async def waits_for_ok(page: Page) -> str:
    """The plan in words with its countdown; the pending event's ID."""
    await page.wait_for_selector("#countdown", timeout=60_000)
    text = await page.text_content("#pending") or ""
    assert "pick" in text and "place" in text and "waits for OK" in text, text
    assert await page.is_enabled("#ok") and await page.is_enabled("#veto")
    return text.split(":", 1)[0]


async def run_with_the_page(
    config: Path, session_dir: Path, operate: Injector
) -> tuple[Pipeline, Decision]:
    """Run the loop of ``config`` with the operator page and ``operate`` beside it (it ends the
    run); it must exit 0 with one decision. Returns the pipeline and that decision."""
    pipeline, code = await run_loop(
        config, session_dir, inject=operate, timeout_s=120, prepare=add_operator_page
    )
    assert code == 0
    (decision,) = SessionReader(session_dir).decisions()
    return pipeline, decision


def motion_since(arm: SimArm, mark: int) -> list[str]:
    """The motion commands the firmware received after its ``mark``-th frame."""
    return [Cmd(f.cmd).name for f in arm.emulator.received()[mark:] if f.cmd in MOTION_COMMANDS]


async def test_veto_during_the_confirmation_window_and_the_arm_never_moves(
    tmp_path: Path, chromium: str
) -> None:
    config = ui_config(tmp_path, "127.0.0.1:0")
    marks: dict[str, object] = {}

    async def operate(pipeline: Pipeline) -> None:
        arm = sim_arm(pipeline)
        async with browser_page(chromium) as page:
            await page.goto(await page_url(pipeline))
            await sees_the_loop_live(page)
            event_id = await waits_for_ok(page)
            marks["received"] = len(arm.emulator.received())
            await page.screenshot(path=str(tmp_path / "operator-page.png"))  # README's picture
            await page.click("#veto")
            await until(lambda: bool(pipeline.decisions), "the vetoed decision", 10)
            await page.wait_for_function(
                "document.getElementById('decisions').textContent.includes('vetoed')"
            )
            assert await page.text_content("#event-id") == event_id
            assert await page.get_attribute("#post", "src")  # the marked I⁺ is shown
            await page.click("#pause")
            await until(lambda: pipeline.operator.paused, "assistance paused")
            await page.wait_for_selector("text=assistance paused")
            await page.click("#pause")  # now labelled Resume assistance
            await until(lambda: not pipeline.operator.paused, "assistance resumed")
        marks["moves"] = motion_since(arm, int(str(marks["received"])))
        pipeline.supervisor.request_stop("the test is done")

    _, decision = await run_with_the_page(config, tmp_path / "s", operate)
    assert decision.status is DecisionStatus.VETOED
    assert decision.rejection_reason == "vetoed on the operator page"
    assert decision.actions  # the plan that was vetoed is on record
    assert marks["moves"] == [], f"the arm moved after the veto: {marks['moves']}"
    lines = (tmp_path / "s" / "decisions.jsonl").read_text()
    assert '"executing"' not in lines  # it never got as far as the arm


async def test_pause_during_the_confirmation_window_holds_the_plan(
    tmp_path: Path, chromium: str
) -> None:
    config = ui_config(tmp_path, "0")  # a bare port: localhost
    marks: dict[str, object] = {}

    async def operate(pipeline: Pipeline) -> None:
        arm = sim_arm(pipeline)
        url = await page_url(pipeline)
        assert url.startswith("http://127.0.0.1:")
        async with browser_page(chromium) as page:
            await page.goto(url)
            await waits_for_ok(page)
            marks["received"] = len(arm.emulator.received())
            await page.click("#pause")
            await page.wait_for_selector("text=assistance paused")
            await until(lambda: bool(pipeline.decisions), "the held decision", 10)
            assert await page.text_content("#pause") == "Resume assistance"
        marks["moves"] = motion_since(arm, int(str(marks["received"])))
        pipeline.supervisor.request_stop("the test is done")

    _, decision = await run_with_the_page(config, tmp_path / "s", operate)
    assert decision.status is DecisionStatus.VETOED
    assert decision.rejection_reason == "assistance is paused on the operator page"
    assert marks["moves"] == [], f"the arm moved while paused: {marks['moves']}"


async def test_stop_during_the_motion_reaches_the_arm_within_200_ms_and_a_token_is_required(
    tmp_path: Path, chromium: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ASSISTD_UI_TOKEN", TOKEN)
    config = ui_config(tmp_path, "0.0.0.0:0")
    marks: dict[str, float] = {}

    async def operate(pipeline: Pipeline) -> None:
        arm = sim_arm(pipeline)
        url = await page_url(pipeline)
        async with httpx.AsyncClient() as client:
            refused = await client.get(url + "api/state")
            assert refused.status_code == 401
            refused = await client.post(url + "api/stop", headers={"X-Assistd-Request": "1"})
            assert refused.status_code == 401
        async with browser_page(chromium) as page:
            await page.goto(url)
            await page.wait_for_selector("text=needs its token")
            await page.goto(url + "#token=" + TOKEN)
            await page.reload()  # the token is kept for the tab, and gone from the address
            assert TOKEN not in page.url
            await sees_the_loop_live(page)
            await waits_for_ok(page)
            await page.click("#ok")
            await until(lambda: arm.emulator.snapshot().moving, "the arm moving", 30)
            received = len(arm.emulator.received())
            clicked = time.monotonic()
            await page.click("#stop")
            await until(
                lambda: any(f.cmd == Cmd.STOP for f in arm.emulator.received()[received:]),
                "the stop at the firmware",
                5,
            )
            stop = next(f for f in arm.emulator.received()[received:] if f.cmd == Cmd.STOP)
            marks["stop_after_s"] = stop.monotonic - clicked
            marks["received"] = received
            await until(lambda: bool(pipeline.decisions), "the stopped decision", 30)
            await page.wait_for_selector("text=assistance paused")
            await page.click("#pause")  # Resume assistance
            await until(lambda: not pipeline.operator.paused, "assistance resumed")
        pipeline.supervisor.request_stop("the test is done")

    pipeline, decision = await run_with_the_page(config, tmp_path / "s", operate)
    print("stop reached the firmware after", marks["stop_after_s"])
    assert marks["stop_after_s"] <= STOP_WITHIN_S, marks
    assert decision.status is DecisionStatus.FAILED
    assert decision.verification is not None and decision.verification.failure == "Stopped"
    assert_stopped_since(sim_arm(pipeline).emulator, int(marks["received"]))


# --- the command line: one clear line for each address it cannot serve ----------------------


def test_a_page_off_localhost_without_a_token_is_refused_before_anything_starts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ASSISTD_UI_TOKEN", raising=False)
    config = write_loop_config(tmp_path)
    result = CliRunner().invoke(
        app, ["run", "--config", str(config), "--ui", "0.0.0.0:8080", "--max-events", "1"]
    )
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines()[-1] == (
        "error: ui.listen 0.0.0.0:8080 is not a loopback address: the operator page needs a "
        "token there (export ASSISTD_UI_TOKEN or set ui.token_file)"
    )
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").rglob("session.json"))


def test_a_malformed_address_and_a_confirmation_without_a_page_are_config_errors(
    tmp_path: Path,
) -> None:
    config = write_loop_config(tmp_path)
    result = CliRunner().invoke(app, ["run", "--config", str(config), "--ui", "localhost"])
    assert result.exit_code == 2
    assert "ui.listen" in result.output and "is not HOST:PORT" in result.output
    config = write_loop_config(tmp_path, planner='kind = "rules"\nconfirm = "ui"')
    result = CliRunner().invoke(app, ["check-config", str(config)])
    assert result.exit_code == 2
    assert 'planner.confirm = "ui" needs the operator page' in result.output


def test_a_port_already_taken_stops_the_daemon_with_one_line(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        config = write_loop_config(tmp_path)
        result = CliRunner().invoke(
            app, ["run", "--config", str(config), "--ui", f"127.0.0.1:{port}"]
        )
    assert result.exit_code == 2, result.output
    assert f"ui.listen 127.0.0.1:{port}: cannot listen there" in result.output
