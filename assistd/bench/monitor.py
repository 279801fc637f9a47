"""``assistd bench``: speed figures measured on simulated footage, on one core.

Every benchmark renders its footage with the simulator (the demo scenario with its person, and
the distractors of the monitor tests) and times only the stage under test; OpenCV is held to
one thread so the figures mean "one core" on any machine.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import cv2

from assistd.config import MonitorConfig
from assistd.events.monitor import EventMonitor
from assistd.events.roi import workspace_roi
from assistd.sim.human import Hover, Move, Pause, Step
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.scene_events import ExposureStep, Flicker


def bench_footage(seed: int = 0) -> SimScene:
    """Two moves (one with a still hand), a hover, an exposure step and a flicker."""
    scenario = get_scenario("demo")
    first, second = scenario.actions[:2]
    steps: list[Step] = [
        Pause(1.0),
        Move(first.block_id, first.target, hesitate_s=1.0),
        Hover(at=(0.13, 0.0), hold_s=1.0),
        Move(second.block_id, second.target),
    ]
    return SimScene(
        scenario,
        seed=seed,
        steps=steps,
        events=[ExposureStep(at_s=2.0, gain=1.15), Flicker(at_s=2.6, frames=2)],
    )


@dataclass
class MonitorRun:
    frames: int
    seconds: float
    events: int
    discarded: int

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def _time_monitor(config: MonitorConfig, seed: int, max_frames: int | None) -> MonitorRun:
    scene = bench_footage(seed)
    monitor = EventMonitor(config, functools.partial(workspace_roi, scene.calibration))
    total = scene.n_frames or 0
    count = min(total, max_frames) if max_frames else total
    busy = 0.0
    for k in range(count):
        frame = scene.render(k)  # not timed: the renderer is not the monitor
        start = time.perf_counter()
        monitor.feed(frame)
        busy += time.perf_counter() - start
    return MonitorRun(count, busy, monitor.stats.events, monitor.stats.discarded)


def bench_monitor(seed: int = 0, max_frames: int | None = None) -> dict[str, Any]:
    """The monitor (DIS at 160 px) against full-resolution Farneback, same state machine."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        ours = _time_monitor(MonitorConfig(), seed, max_frames)
        baseline = _time_monitor(MonitorConfig(flow="farneback", flow_width=640), seed, max_frames)
    finally:
        cv2.setNumThreads(threads)
    return {
        "frames": ours.frames,
        "resolution": "640x480 colour + depth",
        "monitor_fps": round(ours.fps, 1),
        "monitor_ms_per_frame": round(1000 * ours.seconds / max(ours.frames, 1), 3),
        "monitor_events": ours.events,
        "monitor_discarded": ours.discarded,
        "farneback_fps": round(baseline.fps, 1),
        "farneback_ms_per_frame": round(1000 * baseline.seconds / max(baseline.frames, 1), 3),
        "farneback_events": baseline.events,
        "farneback_discarded": baseline.discarded,
        "speedup": round(ours.fps / baseline.fps, 1) if baseline.fps else None,
        "same_events": ours.events == baseline.events,
    }


def bench_sim(seed: int = 0, frames: int = 300) -> dict[str, Any]:
    """Simulator frames per second at 640×480 with the person in view (one core)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        scene = bench_footage(seed)
        count = min(frames, scene.n_frames or frames)
        start = time.perf_counter()
        for k in range(count):
            scene.render(k)
        elapsed = time.perf_counter() - start
    finally:
        cv2.setNumThreads(threads)
    fps = count / elapsed
    return {
        "frames": count,
        "resolution": f"{scene.intrinsics.width}x{scene.intrinsics.height}",
        "sim_fps": round(fps, 1),
        "ms_per_frame": round(1000 * elapsed / count, 2),
        "real_time_factor_at_30fps": round(fps / 30, 1),
    }
