"""OpenCV's worker threads for the daemon: one, by default (``perception.opencv_threads``).

OpenCV splits a call over a pool of one thread per core. The daemon's calls are small (the
monitor's per-frame images, a parse's block-sized crops), so the split costs more than it
saves: on this 2-core machine one thread cut ~1 ms of CPU a frame (ours by thread, 2.5 → 1.3
ms at 30 FPS) and 25–40 % of a parse's CPU, with the parse no slower (docs/benchmarks.md).
The setting is the process's; cv2 is imported only when the daemon builds its pipeline.
"""

from __future__ import annotations


def set_opencv_threads(count: int) -> int:
    """Give OpenCV ``count`` worker threads (0: its own default, one per core); returns the
    count OpenCV reports now."""
    import cv2

    cv2.setNumThreads(count if count > 0 else -1)  # OpenCV: 0 runs serially, < 0 resets
    return int(cv2.getNumThreads())
