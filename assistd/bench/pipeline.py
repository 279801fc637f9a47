"""``assistd bench pipeline``: the whole daemon on the simulator, timed from outside.

It runs the pipeline ``assistd run`` builds — the simulated camera, the event monitor, the depth
parser, the rules planner (no model, a few milliseconds of Python, so the overhead is assistd's
own), the emulated myCobot driven by pymycobot over a pty, the session recorder — with the
probes of :mod:`assistd.bench.loop_probes`, and reports the local overhead per stage, the
event-loop lag, payload bytes and planner calls. What each figure means: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import asyncio
import collections
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from assistd.bench.loop_probes import EventTimes, LagProbe, TimedTrigger, Timeline, instrument
from assistd.bench.sim_loop import (
    TARGETS,
    dir_bytes,
    failure_counts,
    load_1min,
    machine,
    run_with,
    sim_elapsed,
    sim_loop_config,
    work_dir,
)
from assistd.config import Config, SimCamera, UiConfig
from assistd.loop.monitor_stage import open_trigger
from assistd.loop.pipeline import Pipeline, build_pipeline
from assistd.planning.base import PayloadObject
from assistd.session.recorder import SessionRecorder


async def bench_pipeline(
    *,
    events: int = 8,
    speed: float = 1.0,
    scenario: str = "sim40",
    seed: int = 0,
    suite: str = "demo",
    trials: int | None = None,
    timeout_s: float | None = None,
    out: Path | None = None,
    page_fps: float | None = None,
) -> dict[str, Any]:
    """Run the loop for ``events`` decisions at ``speed`` (1: real time, 30 FPS), then the
    ``suite``'s decision points (the first ``trials``; 0 skips them) in proposed and always-on
    mode. ``timeout_s`` (default: 90 s per event) ends a run that stops producing events.
    ``page_fps`` serves the operator page with a viewer open on it (``page_viewer``) taking
    that many live images a second."""
    config = sim_loop_config(scenario=scenario, seed=seed, speed=speed)
    if page_fps is not None:
        ui = UiConfig(listen="127.0.0.1:0", image_fps=page_fps)
        config = config.model_copy(update={"ui": ui})
    load = load_1min()
    with work_dir(out) as work:
        result = await _pipeline_run(config, work / "session", events, timeout_s or 90.0 * events)
        if trials != 0:
            result["calls_per_decision_point"] = await calls_per_decision_point(
                config, suite, trials, seed, work / "eval"
            )
    result["targets"] = {k: v for k, v in TARGETS.items() if not k.startswith("rss")}
    result["machine"] = machine(load)
    return result


async def _pipeline_run(
    config: Config, session_dir: Path, events: int, timeout_s: float
) -> dict[str, Any]:
    timeline = Timeline()
    session = SessionRecorder(session_dir, config, "bench pipeline")
    pipeline = build_pipeline(
        config,
        session,
        max_events=events,
        duration_s=timeout_s,
        on_event=lambda record: timeline.mark(record["event_id"], "received"),
        on_decision=lambda decision: timeline.mark(decision.event_id, "decided"),
        trigger=TimedTrigger(open_trigger(config), timeline),
    )
    planner = instrument(pipeline, timeline)
    probe = LagProbe(in_flight=timeline.deciding)
    helpers = [probe.run]
    viewed: dict[str, int] = {}
    if config.ui.listen is not None:
        from assistd.ui.server import add_operator_page  # aiohttp: the ui extra

        add_operator_page(pipeline)
        helpers.append(lambda: _view_page(pipeline, config.ui.image_fps, viewed))
    started = time.monotonic()
    code = await run_with(pipeline, *helpers)
    wall_s = time.monotonic() - started

    def span(times: EventTimes, start: str, end: str) -> float | None:
        a, b = getattr(times, start), getattr(times, end)
        return None if a is None or b is None else float(b - a)

    marks = [timeline.events.get(d.event_id, EventTimes()) for d in pipeline.decisions]
    moved = [t for t in marks if t.first_command is not None and t.emitted is not None]
    still = [t for t in marks if t.first_command is None]
    stage_marks = [
        "emitted",
        "received",
        "planning",
        "planned",
        "acting",
        "first_command",
    ]
    stage_names = [
        "to_controller",
        "parse_payload",
        "plan",
        "recheck",
        "ground_to_command",
    ]
    stages = {
        name: summary([s for t in moved if (s := span(t, a, b)) is not None], 1000.0)
        for name, a, b in zip(stage_names, stage_marks[:-1], stage_marks[1:], strict=True)
    }
    calls = [planner.calls.get(d.event_id, 0) for d in pipeline.decisions]
    sizes = [payload_bytes(session.root / "events" / d.event_id) for d in pipeline.decisions]
    dirs = [session.root / "events" / d.event_id for d in pipeline.decisions]
    lag = probe.all.summary_ms()
    return {
        "exit_code": code,
        "stop_reason": pipeline.supervisor.stop_reason,
        "speed": config.camera.speed if isinstance(config.camera, SimCamera) else None,
        "wall_s": round(wall_s, 1),
        "simulated_s": round(sim_elapsed(pipeline.stats) or 0.0, 1),
        "frames": pipeline.stats.frames,
        "fps": round(pipeline.stats.rate(), 1),
        "frames_dropped": pipeline.frames.stats.dropped,
        "decisions": len(pipeline.decisions),
        "by_status": dict(collections.Counter(d.status.value for d in pipeline.decisions)),
        "failures": failure_counts(pipeline.decisions),
        "local_overhead_ms": summary(
            [s for t in moved if (s := span(t, "emitted", "first_command")) is not None], 1000.0
        ),
        "overhead_stages_ms": stages,
        "decision_without_arm_ms": summary(
            [s for t in still if (s := span(t, "emitted", "decided")) is not None], 1000.0
        ),
        "planner_latency_ms": summary(planner.latencies_s, 1000.0, 2),
        "i_plus_parsed_ahead": _parsed_ahead(pipeline),
        "loop_lag": lag,
        "loop_lag_deciding": probe.in_flight.summary_ms(),
        "supervisor_lag_max_ms": round(1000 * pipeline.supervisor.loop_lag_max_s, 1),
        "payload_bytes": summary([s for s in sizes if s is not None], digits=0),
        "event_dir_bytes": summary([dir_bytes(p) for p in dirs if p.is_dir()], digits=0),
        "planner_calls_per_decision": dict(sorted(collections.Counter(calls).items())),
        "one_planner_call_per_decision": bool(calls) and all(c == 1 for c in calls),
        "page": None
        if config.ui.listen is None
        else {"image_fps": config.ui.image_fps, "answers": viewed, "wall_s": round(wall_s, 1)},
    }


async def _view_page(pipeline: Pipeline, fps: float, counts: dict[str, int]) -> None:
    """Keep a viewer process on the operator page while the loop runs; its answer counts go
    to ``counts`` when it is stopped."""
    while pipeline.state.ui_url is None:  # noqa: ASYNC110 - set by the ui stage, no event
        await asyncio.sleep(0.05)
    viewer = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "assistd.bench.page_viewer",
        pipeline.state.ui_url,
        str(fps),
        stdout=asyncio.subprocess.PIPE,
    )
    try:
        await asyncio.Event().wait()
    finally:
        viewer.terminate()
        out, _ = await viewer.communicate()
        counts.update(json.loads(out or b"{}"))


async def calls_per_decision_point(
    config: Config, suite: str, limit: int | None, seed: int, out: Path
) -> dict[str, Any]:
    """Planner queries per decision point: :mod:`assistd.eval` trials of ``suite`` in proposed
    and always-on mode (always-on queries on its schedule until a plan acts, at most three)."""
    from assistd.eval.runner import EvalSettings, run_eval

    settings = EvalSettings(
        suite=suite, modes=("proposed", "always_on"), seed=seed, limit=limit, trial_timeout_s=180
    )
    records = await run_eval(config, settings, out, progress=lambda line: None)
    by_mode: dict[str, Any] = {}
    for mode in settings.modes:
        mine = [r for r in records if r.mode == mode]
        calls = [r.planner_calls for r in mine]
        sent = []
        for record in mine:
            events = out / "trials" / record.trial_id.replace("@", "_") / "events"
            sizes = [payload_bytes(p) for p in sorted(events.iterdir())] if events.is_dir() else []
            sent.append(sum(s for s in sizes if s is not None))
        by_mode[mode] = {
            "trials": len(mine),
            "calls": summary(calls, digits=2),
            "calls_each": calls,
            "payload_bytes": summary(sent, digits=0),
            "statuses": [r.status.value for r in mine],
        }
    return {"suite": suite, **by_mode}


def payload_bytes(event_dir: Path) -> int | None:
    """What the planner was given for one event, in bytes: its JPEGs as written (the labels
    ``event.json`` lists) plus the ID list as compact JSON; None without an ``event.json``."""
    meta_file = event_dir / "event.json"
    if not meta_file.is_file():
        return None
    meta = json.loads(meta_file.read_text(encoding="utf-8"))
    images = sum((event_dir / f"{label}.jpg").stat().st_size for label in meta["images"])
    objects = [
        PayloadObject(o["id"], (o["anchor"][0], o["anchor"][1])).as_json()
        for o in meta["payload_objects"]
    ]
    return images + len(json.dumps(objects, separators=(",", ":")))


def summary(values: Sequence[float], scale: float = 1.0, digits: int = 1) -> dict[str, Any]:
    """n, p50, mean and max of ``values`` times ``scale`` (None for an empty list)."""
    if not values:
        return {"n": 0, "p50": None, "mean": None, "max": None}
    array = np.asarray(values, np.float64) * scale
    return {
        "n": len(values),
        "p50": round(float(np.percentile(array, 50)), digits),
        "mean": round(float(array.mean()), digits),
        "max": round(float(array.max()), digits),
    }


def _parsed_ahead(pipeline: Pipeline) -> dict[str, int]:
    """How many events found I⁺ already parsed (assistd.perception.early_parse)."""
    controller = pipeline.controller
    if controller is None:
        return {"hits": 0, "misses": 0}
    return {"hits": controller.lookahead.hits, "misses": controller.lookahead.misses}
