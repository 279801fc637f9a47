"""The daemon's loop on the simulator, as ``bench pipeline`` and ``bench soak`` run it.

What both benches share: the configuration they run, the targets they report against, a work
folder, the run with probes beside it, and the figures both report (the machine, the session's
bytes, why decisions failed).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import os
import platform
import tempfile
from collections.abc import Callable, Coroutine, Iterator, Sequence
from pathlib import Path
from typing import Any

from assistd.config import ArmConfig, CalibrationConfig, Config, PlannerConfig, SimCamera
from assistd.geometry.calibration import DEFAULT_DIR
from assistd.loop.monitor_stage import FrameStats
from assistd.loop.pipeline import Pipeline
from assistd.planning.base import Mode
from assistd.types import Decision

TARGETS = {
    "local_overhead_ms": 100.0,
    "loop_lag_p99_ms": 20.0,
    "planner_calls_per_decision_proposed": 1,
    "rss_growth_mb_per_30_sim_min": 10.0,
}
"""Issue 8's targets, memory growth tightened by issue 20 (from 20 MB); the benchmarks report
against them, they do not enforce them."""


def sim_loop_config(
    *, scenario: str = "sim40", seed: int = 0, speed: float = 1.0, mode: Mode = "proposed"
) -> Config:
    """``configs/sim.toml``'s loop: sim camera and arm, rules planner, the repository's
    calibration; the person waits 30 simulated seconds for the robot's turn."""
    return Config(
        camera=SimCamera(scenario=scenario, seed=seed, speed=speed, person_wait_s=30.0),
        planner=PlannerConfig(kind="rules", mode=mode),
        arm=ArmConfig(kind="sim"),
        calibration=CalibrationConfig(dir=DEFAULT_DIR, intrinsics_override="intrinsics.json"),
    )


def dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def machine(load_at_start: float | None = None) -> dict[str, Any]:
    """Where the figures were measured: CPUs and the 1-minute load average (others' work on a
    shared machine shows here, and in the lag and overhead figures)."""
    load = load_1min()
    return {
        "cpus": os.cpu_count(),
        "arch": platform.machine(),
        "python": platform.python_version(),
        "load_1min_start": None if load_at_start is None else round(load_at_start, 2),
        "load_1min_end": None if load is None else round(load, 2),
    }


def load_1min() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def sim_elapsed(stats: FrameStats) -> float | None:
    if stats.first_t is None or stats.last_t is None:
        return None
    return stats.last_t - stats.first_t


@contextlib.contextmanager
def work_dir(out: Path | None) -> Iterator[Path]:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        yield out
        return
    with tempfile.TemporaryDirectory(prefix="assistd-bench-") as tmp:
        yield Path(tmp)


async def run_with(pipeline: Pipeline, *helpers: Callable[[], Coroutine[Any, Any, None]]) -> int:
    """Run the pipeline with helper coroutines beside it; they are cancelled when it ends."""
    tasks = [asyncio.create_task(h(), name=f"bench helper {i}") for i, h in enumerate(helpers)]
    try:
        return await pipeline.run()
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def failure_counts(decisions: Sequence[Decision]) -> dict[str, int]:
    """Why decisions failed or were rejected: the verification's label, else the reason's
    first words."""
    why: collections.Counter[str] = collections.Counter()
    for d in decisions:
        if d.status.value in ("failed", "rejected"):
            label = d.verification.failure if d.verification is not None else None
            why[label or (d.rejection_reason or "unknown").split(":")[0][:40]] += 1
    return dict(why)
