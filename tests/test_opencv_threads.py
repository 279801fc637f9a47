"""OpenCV's thread count: what ``perception.opencv_threads`` asks is what OpenCV itself reports,
once the daemon has built its pipeline (a closed loop on the simulator; nothing mocked)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest

from assistd.opencv_threads import set_opencv_threads
from tests.loop_helpers import run_loop, write_loop_config


@pytest.fixture(autouse=True)
def restore_threads() -> Iterator[None]:
    before = cv2.getNumThreads()
    yield
    cv2.setNumThreads(before)


def test_one_thread_and_opencvs_own_default() -> None:
    cv2.setNumThreads(-1)
    default = cv2.getNumThreads()
    assert set_opencv_threads(1) == cv2.getNumThreads() == 1
    assert set_opencv_threads(0) == default  # 0 is OpenCV's choice, not OpenCV's 0 (serial)


def test_the_daemon_gives_opencv_the_configured_count(tmp_path: Path) -> None:
    cv2.setNumThreads(-1)
    for count in (1, 3):
        config = write_loop_config(tmp_path, extra=f"\n[perception]\nopencv_threads = {count}\n")
        pipeline, code = asyncio.run(run_loop(config, tmp_path / f"s{count}", max_events=1))
        assert code == 0, pipeline.supervisor.failure
        assert cv2.getNumThreads() == count
