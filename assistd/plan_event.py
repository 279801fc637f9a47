"""One recorded event planned again (``assistd plan EVENT_DIR``, ``run --replan``), its report."""

from __future__ import annotations

import json
from pathlib import Path

from assistd.config import Config
from assistd.planning.base import Mode, Planner, PlanRequest, PlanResult
from assistd.planning.factory import open_planner
from assistd.planning.prompts import PromptSet
from assistd.planning.replay import ReplayPlanner
from assistd.session.event_dir import EventDir, read_event_dir, write_plan_records

PLANNER_KINDS = ("rules", "openai", "replay")


def build_planner(kind: str, config: Config, event_dir: Path, session: Path | None) -> Planner:
    """The planner ``kind`` with ``config``; replay reads ``session`` or the event dir."""
    if kind == "replay" and session is None:
        return ReplayPlanner.from_event_dir(
            event_dir, prompts=PromptSet.load(config.planner.prompts_dir)
        )
    updated = config.planner.model_copy(update={"kind": kind, "replay_session": session})
    planner = open_planner(config.model_copy(update={"planner": updated}))
    if planner is None:  # pragma: no cover - kind is never "none" here
        raise ValueError(f"planner kind {kind!r} builds no planner")
    return planner


async def plan_recorded(
    event_dir: Path,
    kind: str,
    mode: Mode | None,
    config: Config,
    *,
    session: Path | None = None,
    out: Path | None = None,
) -> tuple[EventDir, PlanRequest, PlanResult]:
    """Read the event, plan it once, optionally write the planner records to ``out``."""
    event = read_event_dir(event_dir)
    planner = build_planner(kind, config, event_dir, session)
    request = PlanRequest(event.event, mode or config.planner.mode, event.payload)
    try:
        result = await planner.plan(request)
    finally:
        await planner.aclose()
    if out is not None:
        write_plan_records(out, result)
    return event, request, result


def report(event: EventDir, request: PlanRequest, result: PlanResult) -> str:
    """The request summary, the raw answer and the validated plan or the rejection."""
    lines = [
        f"request: event {request.event_id} from {event.path}, mode {request.mode}, "
        f"planner {result.planner}, prompt version {result.prompt_version or '-'}",
        "  images: "
        + (
            ", ".join(f"{label} ({len(data)} bytes)" for label, data in request.payload.images)
            or "none"
        ),
    ]
    object_map = request.event.object_map
    lines.append(f"  objects: {len(object_map)}")
    for object_id in object_map.ids():
        obj = object_map[object_id]
        symbol = repr(obj.symbol) if obj.symbol is not None else "unread"
        u, v = obj.anchor
        lines.append(
            f"    {object_id:3d}  anchor [{u:.0f}, {v:.0f}]  symbol {symbol} "
            f"({obj.symbol_confidence:.2f})"
        )
    lines.append(
        f"  calls: {result.planner_calls}, tokens {result.prompt_tokens} in + "
        f"{result.completion_tokens} out, {result.latency_s:.3f} s"
    )
    for call in result.calls:
        what = call.error or f"HTTP {call.status}, finish_reason {call.finish_reason}"
        lines.append(
            f"    turn {call.turn} try {call.attempt}: {what} ({call.latency_s:.3f} s"
            + (f", then {call.backoff_s:.2f} s backoff)" if call.backoff_s else ")")
        )
    lines.append("raw answer:")
    lines.append("  " + (result.raw_answer if result.raw_answer is not None else "(none)"))
    if result.plan is not None:
        lines.append(f"plan ({result.outcome}):")
        lines.append(json.dumps(result.plan.model_dump(mode="json"), indent=2))
    else:
        lines.append(f"rejected: {result.rejection_reason}")
    return "\n".join(lines)
