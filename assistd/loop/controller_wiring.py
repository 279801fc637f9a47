"""Builds the pipeline's decision stage: the controller and everything it drives.

The parser, the planner (and its fallback), the robot phase and the session's sink, with the
callbacks that keep the daemon's state, the session and the rerun log up to date as events
are recorded and decisions made; :func:`~assistd.loop.pipeline.build_pipeline` calls it when
something plans.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

from assistd.arms.base import Arm
from assistd.config import Config
from assistd.events.human_watch import HumanWatch
from assistd.events.records import EventLog, event_record
from assistd.events.roi import workspace_roi
from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger
from assistd.loop.decision_text import describe_decision
from assistd.loop.latest_frame import FrameTap
from assistd.types import Decision, EventSnapshot, ObjectMap, Plan

if TYPE_CHECKING:
    from assistd.loop.controller import Controller
    from assistd.loop.pipeline import DecisionCallback, EventCallback, Pipeline
    from assistd.planning.base import Planner, PlannerPayload

log = get_logger("assistd.pipeline")


def build_controller(
    config: Config,
    calibration: Calibration,
    pipeline: Pipeline,
    arm: Arm,
    tap: FrameTap,
    watch: HumanWatch,
    event_log: EventLog,
    event_seen: EventCallback,
    on_decision: DecisionCallback | None,
    max_events: int | None,
) -> Controller:
    """The decision stage and everything it drives: parser, planner, robot phase, sinks."""
    from assistd.loop.assist_recall import AssistRecall
    from assistd.loop.controller import Controller, NullSink
    from assistd.loop.robot_phase import RobotPhase
    from assistd.loop.session_sink import SessionEventSink
    from assistd.perception.parser import Parser
    from assistd.planning.factory import open_planner
    from assistd.planning.payload import build_payload

    parser = Parser.from_config(config, calibration)
    phase = RobotPhase(config, arm, calibration, parser, tap, watch)

    def ground_check(plan: Plan, objects: ObjectMap) -> str | None:
        frame = tap.latest()
        intrinsics = frame.intrinsics if frame is not None else calibration.intrinsics
        if intrinsics is None:
            return None  # no camera model yet: the robot phase checks again before moving
        return phase.ground_check(plan, objects, intrinsics)

    planner = open_planner(config, ground_check=ground_check, calibration=calibration)
    assert planner is not None  # planner.kind != "none"
    fallback = _fallback_planner(config, calibration, ground_check)
    # The assist memory: each payload carries the history (an undo is noticed there), each
    # decision is recorded (assistd.loop.assist_recall); None with memory.enabled = false.
    recall = AssistRecall.from_config(
        config,
        calibration,
        pipeline.session.root if pipeline.session is not None else None,
        ground=lambda plan, objects, k: phase.grounder(k).ground(plan, objects),
    )

    def payloads(snapshot: EventSnapshot, objects: ObjectMap, mode: str) -> PlannerPayload:
        pre = snapshot.pre if mode in ("proposed",) else None
        clip = snapshot.clip if mode == "always_on" else ()
        crop = None
        if config.perception.payload_crop == "workspace":
            crop = workspace_roi(calibration, snapshot.post.intrinsics)
        payload = build_payload(
            snapshot.post, objects, config.perception, pre=pre, clip=clip, crop=crop
        )
        if recall is None:
            return payload
        return dataclasses.replace(payload, history=recall.history(snapshot, objects))

    def on_event(snapshot: EventSnapshot) -> None:
        event_log.write(snapshot)
        record = event_record(snapshot)
        pipeline.event_records.append(record)
        log.info("event recorded", **record)
        event_seen(record)

    def decided(decision: Decision) -> None:
        pipeline.decisions.append(decision)
        outcome = decision.verification
        if (
            decision.status.value == "failed"
            and outcome is not None
            and outcome.failure
            in (
                "Arm",
                "Safety",
            )
        ):
            pipeline.state.arm_status = f"failed: {outcome.detail[:200]}"
        elif pipeline.state.arm_status == "acting":
            pipeline.state.arm_status = "ready"
        pipeline.state.last_decision = {
            "event_id": decision.event_id,
            "status": decision.status.value,
            "summary": describe_decision(decision),
        }
        pipeline.publish_state()
        if pipeline.rerun is not None:
            frame = tap.latest()
            pipeline.rerun.decision(frame.timestamp if frame else 0.0, decision)
        if recall is not None:
            recall.decided(decision)
        if on_decision is not None:
            on_decision(decision)

    done: list[str] = []

    def event_done(event_id: str) -> None:
        done.append(event_id)
        if max_events is not None and len(done) >= max_events:
            pipeline.supervisor.request_stop(f"--max-events {max_events} reached")

    sink = (
        SessionEventSink(pipeline.session, min_free_mb=config.session.min_free_mb)
        if pipeline.session is not None
        else NullSink()
    )
    controller = Controller(
        events=pipeline.events,
        gate=pipeline.trigger,
        parser=parser,
        payloads=payloads,
        planner=planner,
        fallback=fallback,
        mode=config.planner.mode,
        actuator=phase,
        latest_frame=tap.latest,
        on_event=on_event,
        sink=sink,
        on_decision=decided,
        on_phase=lambda phase: _on_phase(pipeline, phase),
        replan_on_failure=config.planner.replan_on_failure,
        on_event_done=event_done,
        operator=pipeline.operator,
    )
    pipeline.controller = controller
    return controller


def _on_phase(pipeline: Pipeline, phase: str) -> None:
    if phase == "executing":
        pipeline.state.arm_status = "acting"
    pipeline.publish_state(phase)


def _fallback_planner(
    config: Config, calibration: Calibration, ground_check: Callable[[Plan, ObjectMap], str | None]
) -> Planner | None:
    """``planner.fallback``: what decides while the model cannot be reached."""
    if config.planner.kind != "openai" or config.planner.fallback == "none":
        return None
    from assistd.planning.rules import RulesPlanner

    return RulesPlanner(
        calibration,
        min_symbol_confidence=config.planner.min_symbol_confidence,
        ground_check=ground_check,
    )
