"""``assistd bench frames``: the daemon's CPU per frame on a recording, beside the SDK's own.

The recording (a RealSense ``.bag``/``.db3``; by default the simulator's demo exported to a
``.db3``) is played four ways in this process, one after the other, each measured on the
process's own CPU clock (user + sys, every thread, the SDK's included), at two paces — max
speed, and the recorded rate as a camera delivers:

1. **the SDK alone**: the recording source reads every frame (playback, and the copy of colour
   and depth out of the SDK's buffers into the frame pool) and nothing else;
2. **the daemon**: the pipeline of ``assistd replay REC --speed S --planner none`` — capture,
   monitor, state.

Ours per frame is (2) minus (1) at the same pace, two ways: the whole process's CPU, and that
of every thread but the SDK's playback (:mod:`assistd.bench.thread_cpu`), the largest and
noisiest share of both runs. The four runs are repeated ``runs`` times,
interleaved, and the median difference is the figure (the machine's speed drifts between
runs). The monitor's share is timed on its worker thread's own CPU clock, frame by frame. What
the figures mean: docs/benchmarks.md.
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
from assistd.bench.thread_cpu import ThreadCpu, start_pools
from assistd.config import Config, RecordingCamera
from assistd.errors import EndOfStream
from assistd.geometry.calibration import load_for_run
from assistd.loop.monitor_stage import Trigger, open_trigger
from assistd.loop.pipeline import build_pipeline
from assistd.opencv_threads import set_opencv_threads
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


async def sdk_alone(recording: Path, *, real_time: bool) -> dict[str, Any]:
    """Every frame read through the recording source, nothing done with it."""
    source = RealSenseSource(RecordingCamera(path=recording, real_time=real_time))
    cpu, wall = process_cpu_s(), time.monotonic()
    frames = 0
    with ThreadCpu() as threads:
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
    figures = _figures(frames, process_cpu_s() - cpu, time.monotonic() - wall, threads)
    figures["buffers_allocated"] = _allocated(source)
    return figures


def _allocated(source: RealSenseSource) -> int:
    """Colour buffers the frame pool mapped (:attr:`PoolStats.allocated`): the most frames held
    at once, plus one, plus any mapped again after a burst's were given back."""
    return sum(s.allocated for k, s in source.frame_pool.stats().items() if k.endswith("uint8"))


async def daemon(config: Config, recording: Path, *, real_time: bool) -> dict[str, Any]:
    """The replay pipeline with nothing planning (events are detected and dropped)."""
    camera = RecordingCamera(path=recording, real_time=real_time)
    cfg = config.model_copy(update={"camera": camera})
    calibration = load_for_run(cfg)
    feed = TimedFeed(open_trigger(cfg, calibration=calibration))
    pipeline = build_pipeline(cfg, None, trigger=feed, calibration=calibration, log_every_s=1e9)
    cpu, wall = process_cpu_s(), time.monotonic()
    with ThreadCpu() as threads:
        code = await pipeline.run()
    figures = _figures(
        pipeline.stats.frames, process_cpu_s() - cpu, time.monotonic() - wall, threads
    )
    monitor = np.asarray(feed.cpu_s) * 1000.0
    source = pipeline.source
    figures.update(
        buffers_allocated=_allocated(source) if isinstance(source, RealSenseSource) else None,
        exit_code=code,
        events=len(pipeline.event_records),
        dropped=pipeline.frames.stats.dropped,
        monitor_cpu_ms={
            "mean": round(float(monitor.mean()), 3) if monitor.size else None,
            "p95": round(float(np.percentile(monitor, 95)), 3) if monitor.size else None,
        },
    )
    return figures


def _figures(frames: int, cpu_s: float, wall_s: float, threads: ThreadCpu) -> dict[str, Any]:
    by_kind = threads.seconds()

    def per_frame(seconds: float | None) -> float | None:
        return round(1000.0 * seconds / frames, 3) if frames and seconds is not None else None

    return {
        "frames": frames,
        "cpu_s": round(cpu_s, 3),
        "wall_s": round(wall_s, 3),
        "cpu_ms_per_frame": per_frame(cpu_s),
        "fps": round(frames / wall_s, 1) if wall_s > 0 else None,
        "threads_cpu_s": by_kind,
        "own_threads_ms_per_frame": per_frame(_own(by_kind)),
    }


def _own(by_kind: dict[str, float | None]) -> float | None:
    """CPU of the threads that are not the SDK's playback: Python's and the native pools'."""
    python, pools = by_kind["python"], by_kind["native_pool"]
    return None if python is None or pools is None else python + pools


async def bench_frames(
    recording: Path | None = None,
    *,
    config: Config | None = None,
    seconds: float = 20.0,
    runs: int = 3,
    out: Path | None = None,
) -> dict[str, Any]:
    """The four runs on ``recording`` (default: ``seconds`` of the demo scenario, exported),
    ``runs`` times over."""
    load = load_1min()
    config = config or Config()
    paces: dict[str, list[dict[str, Any]]] = {"max_speed": [], "real_time": []}
    set_opencv_threads(config.perception.opencv_threads)  # as the daemon will, from the start
    start_pools()  # before the first run: a pool is ours, a thread started in a run the SDK's
    with work_dir(out) as work:
        source = "recording"
        if recording is None:
            from assistd.sim.export import export_scenario  # the simulator: the sim extra

            recording, source = work / "demo.db3", f"the simulator's demo, {seconds:g} s"
            await asyncio.to_thread(export_scenario, "demo", recording, seconds=seconds)
        for _ in range(runs):
            for pace, real_time in (("max_speed", False), ("real_time", True)):
                sdk = await sdk_alone(recording, real_time=real_time)
                run = await daemon(config, recording, real_time=real_time)
                for mine, theirs in (
                    ("ours_ms_per_frame", "cpu_ms_per_frame"),
                    ("ours_by_thread_ms_per_frame", "own_threads_ms_per_frame"),
                ):
                    if sdk[theirs] is not None and run[theirs] is not None:
                        run[mine] = round(run[theirs] - sdk[theirs], 3)
                paces[pace].append({"sdk_alone": sdk, "daemon": run})
    return {
        "recording": str(recording) if source == "recording" else source,
        **{pace: _summary(pairs) for pace, pairs in paces.items()},
        "target_ours_ms_per_frame": TARGET_OURS_MS,
        "machine": machine(load),
    }


def _summary(pairs: list[dict[str, Any]]) -> dict[str, Any]:
    """The runs at one pace, and the medians over them."""

    def median(values: list[float | None]) -> float | None:
        known = [v for v in values if v is not None]
        return round(float(np.median(known)), 3) if known else None

    return {
        "runs": pairs,
        "sdk_ms_per_frame": median([p["sdk_alone"]["cpu_ms_per_frame"] for p in pairs]),
        "daemon_ms_per_frame": median([p["daemon"]["cpu_ms_per_frame"] for p in pairs]),
        "ours_ms_per_frame": median([p["daemon"].get("ours_ms_per_frame") for p in pairs]),
        "ours_by_thread_ms_per_frame": median(
            [p["daemon"].get("ours_by_thread_ms_per_frame") for p in pairs]
        ),
        "monitor_ms_mean": median([p["daemon"]["monitor_cpu_ms"]["mean"] for p in pairs]),
    }
