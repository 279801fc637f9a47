"""``assistd report``: a static page per session, checked as text and in headless Chromium
(a screenshot, and every ``<img>`` seen to load, wherever ``--out`` puts the page)."""

from __future__ import annotations

import fcntl
import json
import os
import select
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import Config
from assistd.session import layout
from assistd.session.recorder import SessionRecorder
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.types import DecisionStatus, Outcome, PickAction, PlaceAction
from tests.browser import CHROMIUM_FLAGS, require_chromium
from tests.decision_helpers import rules_decision, waited_decision

HOSTILE = "<script>alert('pwned')</script> I will place 5 right of ="


def _session(tmp_path: Path) -> Path:
    root = tmp_path / "session"
    recorder = SessionRecorder(root, Config(), "run")
    scene = SimScene(get_scenario("demo"), seed=2, scale=0.5)
    for i, event_id in enumerate(["ev-0001", "ev-0002"]):
        folder = recorder.event_dir(event_id)
        cv2.imwrite(str(folder / layout.PRE_IMAGE), scene.render(i * 10).color)
        cv2.imwrite(str(folder / layout.POST_IMAGE), scene.render(i * 10 + 5).color)
        with (root / layout.EVENTS_FILE).open("a") as fh:
            record = {"event_id": event_id, "trigger": "event", "onset_t": 1.0 + i}
            record |= {"offset_t": 2.5 + i, "onset_frame": 30, "offset_frame": 75}
            fh.write(json.dumps(record) + "\n")
    folder = root / layout.EVENTS_DIR / "ev-0001"
    cv2.imwrite(str(folder / layout.VERIFY_IMAGE), scene.render(40).color)
    (folder / layout.PLAN_FILE).write_text(json.dumps({"plan": {"reasoning": HOSTILE}}))
    recorder.record_decision(
        rules_decision(
            "ev-0001",
            DecisionStatus.EXECUTED,
            goal="2+3=5",
            actions=[
                PickAction(type="pick", target_id=4),
                PlaceAction(type="place", reference_id=3, relative_pos="right", offset_scale=1.0),
            ],
            verification=Outcome(verified=True, attempts=1),
            latency_s=0.012,
        )
    )
    recorder.record_decision(waited_decision("ev-0002"))
    recorder.close("completed")
    return root


def test_the_page_shows_each_event_and_escapes_the_model(tmp_path: Path) -> None:
    root = _session(tmp_path)
    result = CliRunner().invoke(app, ["report", str(root)])
    assert result.exit_code == 0, result.output
    page = (root / layout.REPORT_FILE).read_text()
    assert page.count("<section class='event'") == 2
    assert 'src="events/ev-0001/pre.png"' in page and 'src="events/ev-0001/verify.png"' in page
    assert "pick(target_id=4); place(reference_id=3, relative_pos=right" in page
    assert "verified</span> after 1 attempt(s)" in page
    assert "no valid completion" in page
    assert "<script>" not in page and "&lt;script&gt;" in page


def test_a_directory_that_is_not_a_session_is_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "not a session directory" in result.output


def test_a_page_written_elsewhere_links_its_images_relative_to_itself(tmp_path: Path) -> None:
    root = _session(tmp_path / "runs dir")
    out = tmp_path / "elsewhere" / "a b#c" / "page.html"  # a folder that does not exist yet
    result = CliRunner().invoke(app, ["report", str(root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = out.read_text()
    assert 'src="../../runs%20dir/session/events/ev-0001/pre.png"' in page
    assert not (root / layout.REPORT_FILE).exists()
    # --out naming an existing folder writes report.html into it.
    result = CliRunner().invoke(app, ["report", str(root), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    page = (tmp_path / "report.html").read_text()
    assert 'src="runs%20dir/session/events/ev-0001/pre.png"' in page


# --- headless Chromium: one helper finds (or installs) it, one builds its command line ---


@pytest.fixture(scope="module")
def chromium() -> str:
    return require_chromium()


def _chromium_command(binary: str, profile: Path, *extra: str) -> list[str]:
    return [binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *extra]


class _DevTools:
    """Chromium driven over ``--remote-debugging-pipe`` (commands on fd 3, answers on fd 4,
    each a JSON message ended by NUL): the DevTools protocol with nothing to install."""

    def __init__(self, binary: str, profile: Path) -> None:
        def high(fd: int) -> int:  # away from 3 and 4, where the child needs them
            new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
            os.close(fd)
            return new

        cmd_r, self._cmd_w = map(high, os.pipe())
        self._resp_r, resp_w = map(high, os.pipe())

        def wire() -> None:  # in the child: dup2 leaves fds 3 and 4 inheritable
            os.dup2(cmd_r, 3)
            os.dup2(resp_w, 4)

        command = _chromium_command(
            binary, profile, "--remote-debugging-pipe", "--window-size=1200,1600", "about:blank"
        )
        self._proc = subprocess.Popen(
            command,
            preexec_fn=wire,
            close_fds=False,  # our other fds are CLOEXEC; 3 and 4 must survive the exec
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(cmd_r)
        os.close(resp_w)
        self._buffer = b""
        self._next_id = 0

    def _read(self, wanted: Any, timeout: float = 30.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                message: dict[str, Any] = json.loads(raw)
                if wanted(message):
                    return message
            ready, _, _ = select.select([self._resp_r], [], [], deadline - time.monotonic())
            if not ready:
                raise TimeoutError("Chromium did not answer over the DevTools pipe")
            chunk = os.read(self._resp_r, 1 << 16)
            if not chunk:
                raise EOFError("Chromium closed the DevTools pipe")
            self._buffer += chunk

    def call(self, method: str, params: dict[str, Any] | None = None, **kw: str) -> Any:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}, **kw}
        os.write(self._cmd_w, json.dumps(message).encode() + b"\0")
        answer = self._read(lambda m: m.get("id") == message["id"])
        assert "error" not in answer, answer
        return answer["result"]

    def images_of(self, url: str) -> list[tuple[str, int]]:
        """Open ``url`` (its CSP in force) and give each ``<img>``'s src and natural width once
        it has loaded or failed (0: broken). Lazy images are made eager so all are fetched."""
        targets = self.call("Target.getTargets")["targetInfos"]
        target = next(t["targetId"] for t in targets if t["type"] == "page")
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})
        sid = session["sessionId"]
        self.call("Page.enable", sessionId=sid)
        self.call("Page.navigate", {"url": url}, sessionId=sid)
        self._read(lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == sid)
        script = """(async () => {
            const images = Array.from(document.images);
            for (const img of images) img.loading = "eager";
            await Promise.all(images.map((img) => img.decode().catch(() => null)));
            return images.map((img) => [img.getAttribute("src"), img.naturalWidth]);
        })()"""
        params = {"expression": script, "awaitPromise": True, "returnByValue": True}
        result = self.call("Runtime.evaluate", params, sessionId=sid)
        return [(src, width) for src, width in result["result"]["value"]]

    def close(self) -> None:
        try:
            self.call("Browser.close")
            self._proc.wait(timeout=15)
        except (OSError, EOFError, TimeoutError, subprocess.TimeoutExpired):
            self._proc.kill()
            self._proc.wait()
        finally:
            os.close(self._cmd_w)
            os.close(self._resp_r)


@pytest.fixture
def devtools(chromium: str, tmp_path: Path) -> Iterator[_DevTools]:
    browser = _DevTools(chromium, tmp_path / "chromium-profile")
    try:
        yield browser
    finally:
        browser.close()


@pytest.mark.timeout(960)  # only long when Chromium has to be installed first
@pytest.mark.parametrize("where", ["session", "elsewhere"])
def test_every_image_loads_in_chromium_wherever_the_page_is(
    tmp_path: Path, devtools: _DevTools, where: str
) -> None:
    root = _session(tmp_path / "runs dir")
    out = root / layout.REPORT_FILE if where == "session" else tmp_path / "out #1" / "r.html"
    out.parent.mkdir(exist_ok=True)
    flags = [] if where == "session" else ["--out", str(out)]
    result = CliRunner().invoke(app, ["report", str(root), *flags])
    assert result.exit_code == 0, result.output
    images = devtools.images_of(out.as_uri())
    # ev-0001: I⁻, I⁺, verification; ev-0002: I⁻, I⁺. Each at the size of the file on disk.
    assert len(images) == 5, images
    width = cv2.imread(str(root / layout.EVENTS_DIR / "ev-0001" / layout.PRE_IMAGE)).shape[1]
    assert [w for _, w in images] == [width] * 5, f"images that did not load: {images}"


@pytest.mark.timeout(960)  # only long when Chromium has to be installed first
def test_the_page_renders_in_headless_chromium(tmp_path: Path, chromium: str) -> None:
    root = _session(tmp_path)
    page = CliRunner().invoke(app, ["report", str(root)])
    assert page.exit_code == 0
    shot = tmp_path / "report.png"
    subprocess.run(
        _chromium_command(
            chromium,
            tmp_path / "chromium-profile",
            "--hide-scrollbars",
            "--window-size=1100,1400",
            f"--screenshot={shot}",
            (root / layout.REPORT_FILE).as_uri(),
        ),
        check=True,
        capture_output=True,
        timeout=60,
    )
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (1400, 1100)
    # The snapshots loaded: the first event's row of images holds the table's texture, not the
    # flat page background a broken <img> would leave. (The screenshot stays in tmp_path,
    # which pytest keeps for the last few runs.)
    background = np.array([249, 247, 246])  # #f6f7f9 in BGR
    differs = np.abs(image.astype(int) - background).sum(axis=2) > 30
    rows_with_content = differs.mean(axis=1)
    assert (rows_with_content > 0.5).sum() > 150  # at least one 320 px wide row of 3 images
