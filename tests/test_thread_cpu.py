"""Per-thread CPU from the kernel's clocks: a busy Python thread counts as Python's, OpenCV's
own worker threads (native, started by the C++ library before the block) as a native pool. The
SDK's playback threads, started inside a run, are checked in test_bench_frames. Nothing is
mocked; the clocks are the kernel's (/proc/self/task)."""

from __future__ import annotations

import sys
import threading
import time

import cv2
import numpy as np
import pytest

from assistd.bench.thread_cpu import ThreadCpu, start_pools, task_ticks

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")


def spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_every_live_thread_has_a_clock() -> None:
    ticks = task_ticks()
    ours = {t.native_id for t in threading.enumerate()}
    assert ours <= set(ticks) and all(v >= 0 for v in ticks.values())


def test_a_busy_python_thread_is_counted_as_python() -> None:
    spun, release = threading.Event(), threading.Event()

    def work() -> None:
        spin(0.4)
        spun.set()
        release.wait(5)  # alive at the block's last sample (one that ends sooner loses its tail)

    worker = threading.Thread(target=work)
    with ThreadCpu(every_s=0.05) as clocks:
        worker.start()
        assert spun.wait(5)
    release.set()
    worker.join()
    used = clocks.seconds()
    assert used["python"] is not None and 0.38 <= used["python"] <= 0.5, used
    native = [used["native_pool"], used["native_started"]]
    assert None not in native and sum(n or 0.0 for n in native) < 0.03, used


def test_opencvs_own_threads_are_counted_as_native() -> None:
    if cv2.getNumberOfCPUs() < 2:
        pytest.skip("OpenCV runs single-threaded on one CPU")
    image = np.random.default_rng(0).integers(0, 255, (2000, 2000), np.uint8)
    previous = cv2.getNumThreads()
    cv2.setNumThreads(2)
    start_pools()
    try:
        with ThreadCpu(every_s=0.05) as clocks:
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                cv2.GaussianBlur(image, (31, 31), 0)  # split over OpenCV's pool
    finally:
        cv2.setNumThreads(previous)
    used = clocks.seconds()
    assert used["native_pool"] is not None and used["native_pool"] >= 0.2, used
    assert used["python"] is not None and used["python"] >= 0.2, used  # the calling thread
    assert used["native_started"] is not None and used["native_started"] < 0.03, used
