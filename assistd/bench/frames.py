"""``assistd bench frames``: the daemon's CPU per frame on a recording, beside the SDK's own.

The recording (a RealSense ``.bag``/``.db3``; by default the simulator's demo exported to a
``.db3``) is played three ways in this process, one after the other, each measured on the
process's own CPU clock (user + sys, every thread, the SDK's included):

1. **the SDK alone**: the recording source reads every frame (playback, and the copy of colour
   and depth out of the SDK's buffers) and nothing else;
2. **the daemon at max speed**: the pipeline of ``assistd replay REC --speed max --planner
   none`` — capture, monitor, state;
3. **the daemon at real time**: the same, paced at the recorded rate, as a camera delivers.

Ours per frame is (2) or (3) minus (1), over the frames. The monitor's share is timed on its
worker thread's own CPU clock, frame by frame. What the figures mean: docs/benchmarks.md.
"""

from __future__ import annotations

import asyncio
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from assistd.bench.loop_probes import TriggerProbe
from assistd.bench.sim_loop import load_1min, machine, work_dir
from assistd.config import Config, RecordingCamera
from assistd.errors import EndOfStream
from assistd.geometry.calibration import load_for_run
from assistd.loop.monitor_stage import Trigger, open_trigger
from assistd.loop.pipeline import build_pipeline
from assistd.sources.realsense import RealSenseSource
from assistd.types import EventSnapshot, Frame

TARGET_OURS_MS = 2.0
"""Issue 20's target: our CPU per frame at 30 FPS, the SDK's playback excluded (one core)."""


def process_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class TimedFeed(TriggerProbe):
    """The monitor, with the CPU time of each ``feed`` on the thread that runs it."""

    def __init__(self, inner: Trigger) -> None:
        super().__init__(inner)
        self.cpu_s: list[float] = []

    def feed(self, frame: Frame) -> EventSnapshot | None:
        start = time.thread_time()
        try:
            return self.inner.feed(frame)
        finally:
            self.cpu_s.append(time.thread_time() - start)


async def sdk_alone(recording: Path) -> dict[str, Any]:
    """Every frame read through the recording source, nothing done with it."""
    source = RealSenseSource(RecordingCamera(path=recording, real_time=False))
    cpu, wall = process_cpu_s(), time.monotonic()
    frames = 0
    await source.start()
    try:
        while True:
            try:
                await source.read()
            except EndOfStream:
                break
            frames += 1
    finally:
        await source.stop()
    return _figures(frames, process_cpu_s() - cpu, time.monotonic() - wall)


async def daemon(config: Config, recording: Path, *, real_time: bool) -> dict[str, Any]:
    """The replay pipeline with nothing planning (events are detected and dropped)."""
    camera = RecordingCamera(path=recording, real_time=real_time)
    cfg = config.model_copy(update={"camera": camera})
    calibration = load_for_run(cfg)
    feed = TimedFeed(open_trigger(cfg, calibration=calibration))
    pipeline = build_pipeline(cfg, None, trigger=feed, calibration=calibration, log_every_s=1e9)
    cpu, wall = process_cpu_s(), time.monotonic()
    code = await pipeline.run()
    figures = _figures(pipeline.stats.frames, process_cpu_s() - cpu, time.monotonic() - wall)
    monitor = np.asarray(feed.cpu_s) * 1000.0
    figures.update(
        exit_code=code,
        events=len(pipeline.event_records),
        dropped=pipeline.frames.stats.dropped,
        monitor_cpu_ms={
            "mean": round(float(monitor.mean()), 3) if monitor.size else None,
            "p95": round(float(np.percentile(monitor, 95)), 3) if monitor.size else None,
        },
    )
    return figures


def _figures(frames: int, cpu_s: float, wall_s: float) -> dict[str, Any]:
    return {
        "frames": frames,
        "cpu_s": round(cpu_s, 3),
        "wall_s": round(wall_s, 3),
        "cpu_ms_per_frame": round(1000.0 * cpu_s / frames, 3) if frames else None,
        "fps": round(frames / wall_s, 1) if wall_s > 0 else None,
    }


async def bench_frames(
    recording: Path | None = None,
    *,
    config: Config | None = None,
    seconds: float = 20.0,
    out: Path | None = None,
) -> dict[str, Any]:
    """The three runs on ``recording`` (default: ``seconds`` of the demo scenario, exported)."""
    load = load_1min()
    config = config or Config()
    with work_dir(out) as work:
        source = "recording"
        if recording is None:
            from assistd.sim.export import export_scenario  # the simulator: the sim extra

            recording, source = work / "demo.db3", f"the simulator's demo, {seconds:g} s"
            await asyncio.to_thread(export_scenario, "demo", recording, seconds=seconds)
        sdk = await sdk_alone(recording)
        fast = await daemon(config, recording, real_time=False)
        paced = await daemon(config, recording, real_time=True)
    for run in (fast, paced):
        if sdk["cpu_ms_per_frame"] is not None and run["cpu_ms_per_frame"] is not None:
            run["ours_ms_per_frame"] = round(run["cpu_ms_per_frame"] - sdk["cpu_ms_per_frame"], 3)
    return {
        "recording": str(recording) if source == "recording" else source,
        "sdk_alone": sdk,
        "daemon_max_speed": fast,
        "daemon_real_time": paced,
        "target_ours_ms_per_frame": TARGET_OURS_MS,
        "machine": machine(load),
    }
