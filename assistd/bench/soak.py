"""``assistd bench soak``: the whole daemon on accelerated simulated time, for a long run.

The continuous scripted person going from one expression to the next for a budget of
*simulated* minutes (rendering caps the real speed at a few times real time, so both clocks are
reported): resident memory over time, event-loop lag, dropped frames, decisions, and the
asyncio tasks and threads alive before and after. Method and figures: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import asyncio
import collections
import resource
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from assistd.bench import sim_loop
from assistd.bench.loop_probes import LagProbe
from assistd.loop.pipeline import build_pipeline
from assistd.session.recorder import SessionRecorder


async def bench_soak(
    *,
    minutes: float = 30.0,
    speed: float = 20.0,
    scenario: str = "sim40",
    seed: int = 0,
    wall_limit_s: float | None = None,
    sample_every_s: float = 10.0,
    warmup_s: float = 120.0,
    out: Path | None = None,
) -> dict[str, Any]:
    """Run the loop for ``minutes`` of *simulated* time (or until ``wall_limit_s``), sampling
    resident memory every ``sample_every_s`` simulated seconds. Memory growth counts from the
    first sample after ``warmup_s`` simulated seconds (libraries load and caches fill first)."""
    config = sim_loop.sim_loop_config(scenario=scenario, seed=seed, speed=speed)
    tasks_before = asyncio.all_tasks()
    threads_before = _other_threads()
    rss_before = rss_mb()
    load = sim_loop.load_1min()
    samples: list[dict[str, Any]] = []
    started = time.monotonic()
    with sim_loop.work_dir(out) as work:
        session = SessionRecorder(work / "session", config, "bench soak")
        pipeline = build_pipeline(config, session)
        probe = LagProbe()

        def sample(sim_s: float) -> None:
            samples.append(
                {
                    "sim_min": round(sim_s / 60.0, 2),
                    "wall_min": round((time.monotonic() - started) / 60.0, 2),
                    "rss_mb": round(rss_mb(), 1),
                    "decisions": len(pipeline.decisions),
                    "frames_dropped": pipeline.frames.stats.dropped,
                }
            )

        async def budget() -> None:
            due = 0.0
            while True:
                await asyncio.sleep(0.5)
                sim_s = sim_loop.sim_elapsed(pipeline.stats)
                if sim_s is None:
                    continue
                over_wall = wall_limit_s is not None and time.monotonic() - started > wall_limit_s
                if sim_s >= due or sim_s >= 60.0 * minutes or over_wall:
                    sample(sim_s)
                    while due <= sim_s:
                        due += sample_every_s
                if sim_s >= 60.0 * minutes:
                    pipeline.supervisor.request_stop(f"soak: {minutes:g} simulated minutes")
                    return
                if over_wall:
                    pipeline.supervisor.request_stop(f"soak: wall limit {wall_limit_s:g} s")
                    return

        code = await sim_loop.run_with(pipeline, budget, probe.run)
        wall_s = time.monotonic() - started
        session_bytes = sim_loop.dir_bytes(session.root)
    leftover = [t.get_name() for t in asyncio.all_tasks() - tasks_before if not t.done()]
    sim_s = sim_loop.sim_elapsed(pipeline.stats) or 0.0
    return {
        "exit_code": code,
        "stop_reason": pipeline.supervisor.stop_reason,
        "speed_asked": speed,
        "simulated_min": round(sim_s / 60.0, 2),
        "wall_min": round(wall_s / 60.0, 2),
        "real_time_factor": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        "frames": pipeline.stats.frames,
        "frames_dropped": pipeline.frames.stats.dropped,
        "decisions": len(pipeline.decisions),
        "by_status": dict(collections.Counter(d.status.value for d in pipeline.decisions)),
        "failures": sim_loop.failure_counts(pipeline.decisions),
        "session_mb": round(session_bytes / 2**20, 1),
        "loop_lag": probe.all.summary_ms(),
        "supervisor_lag_max_ms": round(1000 * pipeline.supervisor.loop_lag_max_s, 1),
        "rss": _rss_figures(samples, rss_before, rss_mb(), warmup_s),
        "tasks_alive_before": len(tasks_before),
        "tasks_alive_after": len(asyncio.all_tasks()),
        "tasks_left": leftover,
        "threads_before": threads_before,
        "threads_after": _other_threads(),
        "targets": {k: v for k, v in sim_loop.TARGETS.items() if k.startswith("rss")},
        "machine": sim_loop.machine(load),
    }


FLOOR_WINDOW_MIN = 3.0
"""Simulated minutes over which the low-water mark is taken, just after warm-up and at the end."""


def rss_mb() -> float:
    """Resident memory of this process now (VmRSS), or its peak where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _other_threads() -> list[str]:
    """Threads besides the main one and the event loop's worker pool."""
    return sorted(
        t.name
        for t in threading.enumerate()
        if t is not threading.main_thread() and not t.name.startswith("asyncio")
    )


def _rss_figures(
    samples: list[dict[str, Any]], before: float, after: float, warmup_s: float
) -> dict[str, Any]:
    if not samples:
        return {"before_mb": round(before, 1), "after_mb": round(after, 1), "samples": []}
    base = next((s for s in samples if 60.0 * s["sim_min"] >= warmup_s), samples[0])
    tail = [s for s in samples if s["sim_min"] >= base["sim_min"]]
    slope: float | None = None
    if len(tail) >= 3 and tail[-1]["sim_min"] > tail[0]["sim_min"]:
        x = np.array([s["sim_min"] for s in tail])
        y = np.array([s["rss_mb"] for s in tail])
        slope = float(np.polyfit(x, y, 1)[0])
    end = samples[-1]["rss_mb"]
    # Half-way between warm and the end: what still grows once start-up's caches have filled.
    half_min = (tail[0]["sim_min"] + tail[-1]["sim_min"]) / 2
    half = next(s for s in tail if s["sim_min"] >= half_min)
    # Low-water marks: a sample taken while an event's large blocks are alive reads several
    # MB high (docs/benchmarks.md, Memory), the lowest of a window does not.
    window = min(FLOOR_WINDOW_MIN, (tail[-1]["sim_min"] - tail[0]["sim_min"]) / 3)
    floor_warm = min(s["rss_mb"] for s in tail if s["sim_min"] <= tail[0]["sim_min"] + window)
    floor_end = min(s["rss_mb"] for s in tail if s["sim_min"] >= tail[-1]["sim_min"] - window)
    return {
        "before_mb": round(before, 1),
        "first_frame_mb": samples[0]["rss_mb"],
        "warm_mb": base["rss_mb"],
        "warm_at_sim_min": base["sim_min"],
        "end_mb": end,
        "max_mb": max(s["rss_mb"] for s in samples),
        "after_shutdown_mb": round(after, 1),
        "growth_mb": round(end - base["rss_mb"], 1),
        "growth_from_first_frame_mb": round(end - samples[0]["rss_mb"], 1),
        "half_way_mb": half["rss_mb"],
        "half_way_at_sim_min": half["sim_min"],
        "growth_second_half_mb": round(end - half["rss_mb"], 1),
        "trend_mb_per_30_sim_min": None if slope is None else round(30.0 * slope, 1),
        "floor_window_sim_min": round(window, 2),
        "floor_warm_mb": floor_warm,
        "floor_end_mb": floor_end,
        "floor_growth_mb": round(floor_end - floor_warm, 1),
        "samples": samples,
    }
