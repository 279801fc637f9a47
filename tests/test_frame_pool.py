"""The frame pool (assistd/frame_pool.py): a buffer comes back only once no numpy view of it is
left; and the monitor allocates no image-sized array per frame, as tracemalloc counts it."""

from __future__ import annotations

import ctypes
import gc
import pickle
import sys
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from assistd.config import MonitorConfig
from assistd.events.monitor import EventMonitor
from assistd.frame_pool import BufferPool, FramePool
from assistd.types import Frame, Intrinsics

SHAPE = (48, 64, 3)


def test_a_buffer_is_reused_once_the_frame_is_gone() -> None:
    pool = BufferPool(SHAPE, np.uint8)
    first = pool.take()
    first[...] = 7
    address = first.__array_interface__["data"][0]
    del first
    again = pool.take()
    assert again.__array_interface__["data"][0] == address
    assert (pool.stats.allocated, pool.stats.taken) == (1, 2)
    assert again.shape == SHAPE and again.dtype == np.uint8 and again.flags.writeable


@pytest.mark.parametrize(
    "derive",
    [
        lambda a: a[10:20, 5:],  # a crop, as the parser's ROI
        lambda a: a[..., 0],  # one channel
        lambda a: a.reshape(-1),  # a flat view, as the render pipe's
        lambda a: a.transpose(1, 0, 2),
        lambda a: np.asarray(a),
        lambda a: a.view(np.int8)[::2],  # a view of a view
        lambda a: memoryview(a),  # an exporter's hold, not numpy's
    ],
)
def test_a_buffer_is_not_reused_while_any_view_of_it_lives(derive: object) -> None:
    pool = BufferPool(SHAPE, np.uint8)
    frame = pool.take()
    view = derive(frame)  # type: ignore[operator]
    del frame
    gc.collect()
    other = pool.take()
    assert pool.stats.allocated == 2  # a fresh one: the held buffer was not handed out
    assert not np.shares_memory(other, np.asarray(view))
    del view
    gc.collect()
    assert pool.free == 1


def test_a_copy_holds_nothing_of_the_pool() -> None:
    pool = BufferPool(SHAPE, np.uint8)
    frame = pool.take()
    frame[...] = 3
    copies = [pickle.loads(pickle.dumps(frame)), np.array(frame), frame.copy()]
    del frame
    assert pool.free == 1
    assert all(int(c.sum()) == 3 * c.size for c in copies)


def test_a_buffer_released_on_another_thread_comes_back() -> None:
    pool = BufferPool(SHAPE, np.uint8, keep_free=8)
    frames = [pool.take() for _ in range(8)]
    worker = threading.Thread(target=frames.clear)  # the last references die on that thread
    worker.start()
    worker.join()
    assert pool.free == 8
    assert [pool.take() for _ in range(8)] and pool.stats.allocated == 8


def test_returns_beyond_keep_free_are_unmapped_and_the_rest_reused() -> None:
    pool = BufferPool(SHAPE, np.uint8, keep_free=3)
    burst = [pool.take() for _ in range(10)]
    del burst
    assert (pool.free, pool.stats.released) == (3, 7)
    again = [pool.take() for _ in range(3)]
    assert (pool.stats.allocated, pool.free) == (10, 0)  # the three kept were handed out
    assert len({a.__array_interface__["data"][0] for a in again}) == 3


FRAME_BYTES = 640 * 480 * 3


def _proc_status_kb(field: str) -> int:
    """A figure of this process from the kernel's /proc/self/status, in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise AssertionError(f"no {field} in /proc/self/status")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc and /proc")
def test_buffers_are_maps_of_their_own_not_heap_blocks_and_a_bursts_are_given_back() -> None:
    # glibc's own account (mallinfo2) must not see the buffers, and the kernel's (VmRSS) must
    # see a burst's memory go once it is returned beyond keep_free.
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = _MallInfo2
    heap_before = libc.mallinfo2()
    pool = BufferPool((480, 640, 3), np.uint8, keep_free=2)
    burst = [pool.take() for _ in range(30)]
    for frame in burst:
        frame[...] = 1  # touch every page: now resident
    heap_during, rss_during = libc.mallinfo2(), _proc_status_kb("VmRSS")
    in_heap = heap_during.uordblks + heap_during.hblkhd - heap_before.uordblks - heap_before.hblkhd
    assert in_heap < FRAME_BYTES, "the pool's buffers came from malloc"
    del burst, frame
    gc.collect()
    assert (pool.free, pool.stats.released) == (2, 28)
    freed_kb = rss_during - _proc_status_kb("VmRSS")
    assert freed_kb * 1024 > 25 * FRAME_BYTES, f"only {freed_kb} KiB went back to the system"


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


def test_the_frame_pool_keeps_one_pool_per_shape_and_dtype() -> None:
    pool = FramePool()
    color, depth = pool.take((4, 5, 3), np.uint8), pool.take((4, 5), np.uint16)
    assert color.shape == (4, 5, 3) and depth.dtype == np.uint16
    del color, depth
    pool.take((4, 5, 3), np.uint8)
    stats = pool.stats()
    assert stats["4x5x3 uint8"].taken == 2 and stats["4x5x3 uint8"].allocated == 1
    assert stats["4x5 uint16"].allocated == 1


def peak_per_frame_bytes(width: int, height: int) -> int:
    """The most memory one monitor frame allocates at once, as tracemalloc (which sees numpy's
    and OpenCV's arrays) counts it, on frames of ``width``×``height`` with a bar moving."""
    k = Intrinsics(width=width, height=height, fx=600.0, fy=600.0, ppx=width / 2, ppy=height / 2)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (height, width, 3), np.uint8)
    depth = np.full((height, width), 700, np.uint16)
    frames = []
    for i in range(60):
        color = base.copy()
        x = i * width // 80
        color[height // 4 : height // 2, x : x + width // 8] = 255
        frames.append(Frame(color, depth, 0.001, k, i / 30.0, i))
    monitor = EventMonitor(MonitorConfig())
    for frame in frames[:10]:
        monitor.feed(frame)  # the monitor's own buffers are made once
    peaks = []
    tracemalloc.start()
    try:
        for frame in frames[10:]:
            tracemalloc.reset_peak()
            current, _ = tracemalloc.get_traced_memory()
            monitor.feed(frame)
            peaks.append(tracemalloc.get_traced_memory()[1] - current)
    finally:
        tracemalloc.stop()
    return max(peaks)


def test_the_monitor_allocates_no_image_sized_array_per_frame() -> None:
    # The monitor works at flow resolution (160 px wide): what it allocates per frame must not
    # grow with the camera's resolution. One grayscale image at full size would add 0.9 MB
    # between these two (1280x960 against 640x480), a frame copy 3.7 MB.
    small, large = peak_per_frame_bytes(640, 480), peak_per_frame_bytes(1280, 960)
    assert large - small < 100_000, (small, large)
