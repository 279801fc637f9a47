"""The assist memory in the closed loop: what each event is told, what each decision leaves.

:class:`AssistRecall` sits between the decision stage and the session's
:class:`~assistd.session.assist_memory.AssistMemory`, through the two hooks
:func:`~assistd.loop.controller_wiring.build_controller` already has:

* **the payload** (:meth:`AssistRecall.history`, in the payload builder's worker thread): the
  event's work area is read as the rules planner reads it (the row of symbols) and its blocks
  are located in the base frame; the memory compares them with the assists it watches (an
  undo is recorded here, with the event's id) and returns the history the planner is told;
* **the decision** (:meth:`AssistRecall.decided`, on the event loop): the decision is queued,
  then recorded from a worker thread — a plan that moved blocks is grounded again on its
  event's object map to know where each block was put (base-frame mm), and the record is
  appended and fsynced. The next event's payload drains the queue first, so it always sees
  the decision before it.

Nothing here raises into the decision stage: a failure is logged with the event and the
event is planned without a history.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from assistd.config import Config
from assistd.execution.grounded_plan import GroundedPlan, PlaceTarget
from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger
from assistd.planning.arith import normalise
from assistd.planning.history import AssistHistory
from assistd.planning.rules import RulesPlanner
from assistd.session.assist_memory import AssistMemory, DecisionRecord, Placement, Seen
from assistd.types import (
    Decision,
    EventSnapshot,
    Intrinsics,
    ObjectInstance,
    ObjectMap,
    PickAction,
    PlaceAction,
    Plan,
    WaitAction,
)

log = get_logger("assistd.memory")

Ground = Callable[[Plan, ObjectMap, Intrinsics], GroundedPlan]
"""The robot phase's grounding (:meth:`~assistd.execution.grounding.Grounder.ground`)."""

_MAPS_KEPT = 4
"""Event object maps kept until their decisions are recorded: each holds every object's
full-size mask (~3 MB), a decision follows its own event, and one that never comes (a stop
mid-decision) must not keep its map for good."""


def _symbol(obj: ObjectInstance | None) -> str | None:
    if obj is None or obj.symbol is None:
        return None
    return normalise(obj.symbol)


class AssistRecall:
    """Feeds the memory from the decision stage (see the module docstring)."""

    def __init__(
        self,
        memory: AssistMemory,
        calibration: Calibration,
        *,
        ground: Ground | None = None,
        min_symbol_confidence: float = 0.0,
    ) -> None:
        self.memory = memory
        self.calibration = calibration
        self.reader = RulesPlanner(calibration, min_symbol_confidence=min_symbol_confidence)
        self._ground = ground
        self._maps: OrderedDict[str, tuple[ObjectMap, Intrinsics, str]] = OrderedDict()
        self._pending: list[Decision] = []
        self._queue_lock = threading.Lock()
        self._record_lock = threading.Lock()
        self._flushes: set[asyncio.Future[None]] = set()

    @classmethod
    def from_config(
        cls,
        config: Config,
        calibration: Calibration,
        session_root: Path | None,
        *,
        ground: Ground | None = None,
    ) -> AssistRecall | None:
        """The recall of ``config.memory`` on the session (None when the memory is off)."""
        if not config.memory.enabled:
            return None
        return cls(
            AssistMemory.for_session(config.memory, session_root),
            calibration,
            ground=ground,
            min_symbol_confidence=config.planner.min_symbol_confidence,
        )

    # --- the payload --------------------------------------------------------------------

    def history(self, snapshot: EventSnapshot, objects: ObjectMap) -> AssistHistory | None:
        """Observe the event (an undo is recorded now) and return what its planner is told.
        Blocking (a decision's record may be written first): call it from a worker thread."""
        try:
            self.flush()
            expression = self.reader.read_scene(objects).row_text()
            with self._queue_lock:
                self._maps[snapshot.event_id] = (objects, snapshot.post.intrinsics, expression)
                while len(self._maps) > _MAPS_KEPT:
                    self._maps.popitem(last=False)
            self.memory.observe(snapshot.event_id, expression, self._located(objects))
            return self.memory.history(expression)
        except Exception:  # advice only: the event is planned without a history
            log.exception("assist memory failed on an event", event_id=snapshot.event_id)
            return None

    def _located(self, objects: ObjectMap) -> list[Seen]:
        seen: list[Seen] = []
        for object_id in objects.ids():
            obj = objects[object_id]
            if not all(math.isfinite(v) for v in obj.centroid_cam) or obj.centroid_cam[2] <= 0:
                continue
            x, y, _ = (float(v) * 1000.0 for v in self.calibration.camera_to_base(obj.centroid_cam))
            seen.append(Seen(_symbol(obj), x, y))
        return seen

    # --- the decision -------------------------------------------------------------------

    def decided(self, decision: Decision) -> None:
        """Queue ``decision`` and record it from a worker thread; cheap, for the event loop."""
        with self._queue_lock:
            self._pending.append(decision)
        try:
            future = asyncio.get_running_loop().run_in_executor(None, self.flush)
        except RuntimeError:  # no loop (a caller outside the daemon), or one shutting down
            self.flush()
            return
        self._flushes.add(future)
        future.add_done_callback(self._flushed)

    def _flushed(self, future: asyncio.Future[None]) -> None:
        self._flushes.discard(future)
        if not future.cancelled() and future.exception() is not None:
            log.error("assist memory: a decision was not recorded", error=str(future.exception()))

    def flush(self) -> None:
        """Record every queued decision, in order (blocking)."""
        with self._record_lock:
            with self._queue_lock:
                pending, self._pending = self._pending, []
            for decision in pending:
                try:
                    self.memory.record_decision(self._record(decision))
                except Exception:
                    log.exception(
                        "assist memory: decision not recorded", event_id=decision.event_id
                    )

    def _record(self, decision: Decision) -> DecisionRecord:
        with self._queue_lock:
            cached = self._maps.pop(decision.event_id, None)
        status = decision.status.value
        placed: tuple[Placement, ...] = ()
        if cached is not None and status in ("executed", "failed", "dry_run"):
            placed = self._placements(decision, cached[0], cached[1])
        wait = next((a for a in decision.actions if isinstance(a, WaitAction)), None)
        verification = decision.verification
        return DecisionRecord(
            event_id=decision.event_id,
            status=status,
            verified=verification is not None and verification.verified,
            expression=cached[2] if cached is not None else None,
            goal=decision.goal,
            wait_code=wait.code if wait is not None else None,
            replan_of=decision.replan_of,
            placed=placed,
        )

    def _placements(
        self, decision: Decision, objects: ObjectMap, intrinsics: Intrinsics
    ) -> tuple[Placement, ...]:
        """Each block the plan puts down, with where the grounded plan puts it."""
        targets: dict[int, tuple[float, float]] = {}
        if self._ground is not None and decision.actions:
            plan = Plan(reasoning="", goal=decision.goal or "", actions=list(decision.actions))
            try:
                grounded = self._ground(plan, objects, intrinsics)
                targets = {
                    t.object_id: (t.x_mm, t.y_mm)
                    for t in grounded.targets
                    if isinstance(t, PlaceTarget)
                }
            except Exception as exc:  # a plan that no longer grounds: no position, no watch
                log.info(
                    "assist memory: placement not located",
                    event_id=decision.event_id,
                    error=str(exc)[:200],
                )
        placed: list[Placement] = []
        held: int | None = None
        for action in decision.actions:
            if isinstance(action, PickAction):
                held = action.target_id
            elif isinstance(action, PlaceAction) and held is not None:
                reference = objects.objects.get(action.reference_id)
                placed.append(
                    Placement(
                        object_id=held,
                        symbol=_symbol(objects.objects.get(held)),
                        target_mm=targets.get(held),
                        relation=action.relative_pos,
                        reference=_symbol(reference) or str(action.reference_id),
                    )
                )
                held = None
        return tuple(placed)
