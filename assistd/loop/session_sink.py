"""Writes each decision's files into the session: the event directory and ``decisions.jsonl``.

The event directory's format is :mod:`assistd.session.event_dir` (what ``assistd plan``
re-plans); this adds the robot phase (``execution.json``, ``verify.png``). Every write runs in
a worker thread; the decision line is fsynced before the controller moves on.
"""

from __future__ import annotations

import asyncio

from assistd.logs import get_logger
from assistd.loop.controller import ActResult
from assistd.planning.base import PlannerPayload, PlanResult
from assistd.session import layout
from assistd.session.event_dir import write_event_dir, write_plan_records
from assistd.session.recorder import SessionRecorder
from assistd.storage import check_free, recording, write_image, write_json
from assistd.types import Decision, Event

log = get_logger("assistd.session")


class SessionEventSink:
    """Every write raises :class:`~assistd.errors.StorageError` when it fails (see
    :mod:`assistd.storage`), and an event finds ``min_free_mb`` free or is not recorded."""

    def __init__(
        self, recorder: SessionRecorder, *, save_depth: bool = True, min_free_mb: float = 0.0
    ) -> None:
        self.recorder = recorder
        self.save_depth = save_depth
        self.min_free_mb = min_free_mb

    async def event(self, event: Event, payload: PlannerPayload) -> None:
        def write() -> None:
            check_free(self.recorder.root, self.min_free_mb)
            with recording(self.recorder.root):
                folder = self.recorder.event_dir(event.event_id)
                write_event_dir(folder, event, payload, save_depth=self.save_depth)

        await asyncio.to_thread(write)

    async def plan(self, event_id: str, result: PlanResult) -> None:
        def write() -> None:
            with recording(self.recorder.root):
                write_plan_records(self.recorder.event_dir(event_id), result)

        await asyncio.to_thread(write)

    async def act(self, event_id: str, result: ActResult) -> None:
        def write() -> None:
            with recording(self.recorder.root):
                folder = self.recorder.event_dir(event_id)
                write_json(
                    folder / layout.EXECUTION_FILE,
                    {"outcome": result.outcome.model_dump(mode="json"), "steps": result.steps},
                    sort_keys=True,
                    default=str,
                )
            if result.verify_frame is not None:
                write_image(folder / layout.VERIFY_IMAGE, result.verify_frame.color)

        await asyncio.to_thread(write)

    async def decision(self, decision: Decision) -> None:
        await self.recorder.arecord_decision(decision)
