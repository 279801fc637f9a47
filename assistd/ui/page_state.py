"""What the operator page shows, as one JSON-ready dict built on the event loop (cheap: a few
hundred numbers and strings, no images)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from assistd.config import UiConfig
from assistd.loop.decision_text import describe_decision

if TYPE_CHECKING:
    from assistd.loop.pipeline import Pipeline

RHO_POINTS = 300
"""Most ρ(t) samples sent per update (the trace is thinned evenly to fit)."""
DECISIONS_SHOWN = 8


def page_state(pipeline: Pipeline, config: UiConfig) -> dict[str, Any]:
    state, operator = pipeline.state, pipeline.operator
    frame = pipeline.tap.latest()
    samples = list(pipeline.activity.samples)
    step = max(1, len(samples) // RHO_POINTS)
    thinned = samples[::step]
    pending = operator.pending
    now = time.time()
    monitor = pipeline.config.monitor
    last = operator.last_event
    return {
        "phase": state.phase,
        "session": state.session,
        "camera": state.camera,
        "arm": state.arm,
        "arm_status": state.arm_status,
        "planner": state.planner,
        "planner_status": (
            pipeline.controller.planner_status if pipeline.controller else state.planner_status
        ),
        "paused": operator.paused,
        "confirm": operator.confirm,
        "stops": operator.stops,
        "frame": None
        if frame is None
        else {"number": frame.frame_number, "timestamp": round(frame.timestamp, 3)},
        "image_fps": config.image_fps,
        "monitor": {
            "phase": samples[-1][2] if samples else None,
            "onset_threshold": monitor.onset_threshold,
            "offset_threshold": monitor.offset_threshold,
            "window_s": pipeline.activity.seconds,
            "rho": [[round(t, 3), None if r is None else round(r, 4)] for t, r, _ in thinned],
        },
        "last_event": None
        if last is None
        else {
            "event_id": last.event_id,
            "has_pre": last.pre is not None,
            "has_post": last.post_marked is not None,
        },
        "pending": None
        if pending is None
        else {
            "event_id": pending.event_id,
            "plan": pending.text,
            "seconds_left": None
            if pending.deadline is None
            else round(max(0.0, pending.deadline - now), 1),
        },
        "decisions": [
            {
                "event_id": d.event_id,
                "status": d.status.value,
                "summary": describe_decision(d),
            }
            for d in pipeline.decisions[-DECISIONS_SHOWN:][::-1]
        ],
        "counters": state.counters,
    }
