"""The rules planner: a deterministic planner for the number-block task (no model).

It is the task-specific non-VLM baseline and the demo's default. From the post-event object
map alone:

1. **Where each block is.** An object's top-surface centroid (camera frame, from the parser)
   is taken to the robot base frame with the camera-to-base calibration and tested against
   the table regions of ``calibration/workspace.json``: ``work_area`` holds the expression,
   ``candidate_tray`` the candidates. Objects within ``region_margin_m`` of a region count as
   in it (a block put down on the tape); objects elsewhere are ignored. Base-frame regions are
   used rather than image geometry because they are what the calibration defines and do not
   move when the camera is re-aimed.
2. **Reading order** is left to right *in the camera image*, as a person at the camera reads
   the row: by x/z of the camera-frame centroid (the pinhole's image column, no intrinsics
   needed).
3. **Symbols** come from each ObjectInstance's ``symbol`` (the perception side's symbol
   reader); ``None``, an unknown glyph, or a confidence under ``min_symbol_confidence`` is
   unreadable. An unreadable block in the work area makes the expression unreadable (wait),
   unless no reading the reader allows for it (``symbol_could_be``) can be completed; an
   unreadable candidate cannot be chosen, and is not the missing symbol the reader rules out.
4. **The decision.** The row must end with ``=`` and its left-hand side evaluate exactly to a
   whole number; the result's symbols are taken from the candidates (lowest ID first when
   several show the same symbol) and placed right of ``=``, each further one right of the one
   before (multi-digit and negative results in reading order). When the candidates cannot
   spell the result, or the result is not whole, the plan is a wait coded
   ``no_valid_completion`` (``unreadable`` when a missing symbol may be on an unreadable
   candidate, or a completable reading of the row may be the true one). Other waits say what
   is missing: ``not_finished`` (an empty row, no ``=``, a row ending in an operator),
   ``unreadable``, ``ambiguous`` (two ``=``, not an expression), ``other`` (already complete,
   or a right-hand side that does not begin the result). A right-hand side that begins the
   result (a digit the person put down, a placement verification lost track of) is completed.
5. **The person's undo.** A plan that would place a symbol the person took back for the
   expression the work area still reads (the payload's assist history, ``[memory]``'s
   ``after_undo = "do_not_repeat"``) becomes a wait coded ``undone``, its reason naming the
   undone assist (:func:`~assistd.planning.history.repeated_undo`).

The mode changes nothing here: the rules read T⁺ only, never the images, so all four modes
get the same decision (the mode is still recorded with it).
"""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from assistd.geometry.calibration import Calibration
from assistd.geometry.calibration_schema import Rect
from assistd.logs import get_logger
from assistd.planning.arith import ExpressionError, evaluate, normalise, spell
from assistd.planning.base import PlanRequest, PlanResult
from assistd.planning.history import repeated_undo, undone_wait
from assistd.planning.validate import GroundCheck, Limits, Validation, validate_plan
from assistd.types import (
    ObjectInstance,
    ObjectMap,
    PickAction,
    PlaceAction,
    Plan,
    WaitAction,
    WaitCode,
)

log = get_logger("assistd.planning.rules")

NO_COMPLETION = "no valid completion"
_UNREAD = "candidate(s) unreadable"


@dataclass(frozen=True, slots=True)
class _Block:
    id: int
    symbol: str | None
    """Internal symbol, None when unreadable."""
    column: float
    """x/z in the camera frame: increases to the image's right."""
    could_be: tuple[str, ...] | None = None
    """Unreadable: the internal symbols the reader does not rule out; None: any."""

    def may_be(self, symbol: str) -> bool:
        return self.symbol == symbol or (
            self.symbol is None and (self.could_be is None or symbol in self.could_be)
        )


@dataclass(frozen=True, slots=True)
class SceneReading:
    """The work-area row and the candidates, as the rules planner understood the scene."""

    row: tuple[_Block, ...]
    candidates: tuple[_Block, ...]
    ignored: tuple[int, ...]

    def row_text(self) -> str:
        return "".join(b.symbol or "?" for b in self.row)


@dataclass(frozen=True, slots=True)
class Missing:
    """Why the candidates cannot spell the result."""

    what: str
    maybe_unread: bool
    """An unread candidate may be the missing symbol."""


_NOT_COMPLETABLE = frozenset({"no_valid_completion", "ambiguous"})
"""Wait codes of a fully read row that no placement completes (see ``RulesPlanner.decide``)."""


def _rect_distance(rect: Rect, x: float, y: float) -> float:
    dx = max(rect.min[0] - x, 0.0, x - rect.max[0])
    dy = max(rect.min[1] - y, 0.0, y - rect.max[1])
    return math.hypot(dx, dy)


class RulesPlanner:
    """Completes ``a op b =`` with the result blocks from the tray, or waits."""

    def __init__(
        self,
        calibration: Calibration,
        *,
        min_symbol_confidence: float = 0.0,
        region_margin_m: float = 0.02,
        offset_scale: float = 1.0,
        limits: Limits | None = None,
        ground_check: GroundCheck | None = None,
    ) -> None:
        self.calibration = calibration
        self.min_symbol_confidence = min_symbol_confidence
        self.region_margin_m = region_margin_m
        self.offset_scale = offset_scale
        self.limits = limits or Limits()
        self.ground_check = ground_check

    @property
    def name(self) -> str:
        return "rules"

    async def aclose(self) -> None:
        return None

    # --- reading the scene --------------------------------------------------------------

    def _symbol(self, obj: ObjectInstance) -> str | None:
        if obj.symbol is None or obj.symbol_confidence < self.min_symbol_confidence:
            return None
        return normalise(obj.symbol)

    def _could_be(self, obj: ObjectInstance) -> tuple[str, ...] | None:
        if obj.symbol is not None or obj.symbol_could_be is None:
            return None  # read, or read under min_symbol_confidence: it may be anything
        symbols = (normalise(s) for s in obj.symbol_could_be)
        return tuple(dict.fromkeys(s for s in symbols if s is not None))

    def read_scene(self, object_map: ObjectMap) -> SceneReading:
        regions = self.calibration.workspace.regions
        work, tray = regions.work_area, regions.candidate_tray
        row: list[_Block] = []
        candidates: list[_Block] = []
        ignored: list[int] = []
        for object_id in object_map.ids():
            obj = object_map[object_id]
            x, y, z = obj.centroid_cam
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and z > 0):
                ignored.append(object_id)
                continue
            bx, by, _ = (float(v) for v in self.calibration.camera_to_base(np.array([x, y, z])))
            block = _Block(object_id, self._symbol(obj), x / z, self._could_be(obj))
            d_work, d_tray = _rect_distance(work, bx, by), _rect_distance(tray, bx, by)
            if min(d_work, d_tray) > self.region_margin_m:
                ignored.append(object_id)
            elif d_work <= d_tray:
                row.append(block)
            else:
                candidates.append(block)
        row.sort(key=lambda b: b.column)
        candidates.sort(key=lambda b: b.id)
        return SceneReading(tuple(row), tuple(candidates), tuple(ignored))

    # --- deciding -----------------------------------------------------------------------

    def decide(self, object_map: ObjectMap) -> Plan:
        scene = self.read_scene(object_map)
        if not scene.row:
            return _wait("not_finished", "the work area is empty: nothing to complete", "")
        unread = [b for b in scene.row if b.symbol is None]
        if not unread:
            return self._decide_row(scene)
        text = scene.row_text()
        ids = ", ".join(str(b.id) for b in unread)
        cannot = _wait(
            "unreadable", f"cannot read the symbol of block(s) {ids} in the work area", text
        )
        options = [b.could_be for b in unread]
        if not all(options) or math.prod(len(o or ()) for o in options) > 64:
            return cannot  # any symbol (None), no symbol at all (()), or too many to try
        # Each reading the reader allows; none of them completable is no valid completion.
        readings: list[str] = []
        for symbols in itertools.product(*(o or () for o in options)):
            given = dict(zip((b.id for b in unread), symbols, strict=True))
            row = tuple(replace(b, symbol=given.get(b.id, b.symbol)) for b in scene.row)
            plan = self._decide_row(replace(scene, row=row))
            wait = plan.actions[0] if len(plan.actions) == 1 else None
            if not isinstance(wait, WaitAction) or wait.code not in _NOT_COMPLETABLE:
                return cannot
            readings.append("".join(b.symbol or "?" for b in row))
        return _wait(
            "no_valid_completion",
            f"{NO_COMPLETION}: block(s) {ids} in the work area are unread, and no reading the "
            f"reader allows ({', '.join(repr(r) for r in readings)}) can be completed",
            text,
        )

    def _decide_row(self, scene: SceneReading) -> Plan:
        """The decision for a work-area row whose every symbol is read."""
        text = scene.row_text()
        equals = [i for i, b in enumerate(scene.row) if b.symbol == "="]
        if len(equals) != 1:
            code: WaitCode = "not_finished" if not equals else "ambiguous"
            return _wait(code, f"the work area reads {text!r}: no single '=' to complete", text)
        eq_index = equals[0]
        lhs, rhs = text[:eq_index], text[eq_index + 1 :]
        try:
            value = evaluate(lhs)
        except ExpressionError as exc:
            return _wait(
                exc.wait_code, f"the work area reads {text!r}, not an expression: {exc}", text
            )
        result = spell(value)
        if rhs and rhs == result:
            return _wait("other", f"'=' already has a right-hand side: {text!r} is complete", text)
        if rhs and not (result or "").startswith(rhs):
            return _wait(
                "other",
                f"the work area reads {text!r}: '=' already has a right-hand side, and "
                f"{rhs!r} does not begin {lhs} = {result if result is not None else value}",
                text,
            )
        if result is None:
            return _wait(
                "no_valid_completion",
                f"{NO_COMPLETION}: {lhs} = {value} is not a whole number",
                text,
            )
        # What is still missing: the whole result, or the rest of one begun right of "=" (a
        # digit the person put down, or a placement whose verification failed).
        missing = result[len(rhs) :]
        chosen = self._choose(missing, scene.candidates)
        if isinstance(chosen, Missing):
            # The missing symbol may be on a candidate the reader could not read.
            code = "unreadable" if chosen.maybe_unread else "no_valid_completion"
            return _wait(code, f"{NO_COMPLETION}: {lhs} = {result}, but {chosen.what}", text)
        actions: list[PickAction | PlaceAction | WaitAction] = []
        reference = scene.row[-1].id
        for block in chosen:
            actions.append(PickAction(type="pick", target_id=block.id))
            actions.append(
                PlaceAction(
                    type="place",
                    reference_id=reference,
                    relative_pos="right",
                    offset_scale=self.offset_scale,
                )
            )
            reference = block.id
        ids = ", ".join(str(b.id) for b in chosen)
        return Plan(
            reasoning=(
                f"The work area reads {text!r}; {lhs} = {result}. The candidates hold "
                f"{missing!r} as block(s) {ids}, placed right of {scene.row[-1].symbol!r} "
                "in reading order."
            ),
            goal=f"complete {text}{missing}",
            actions=actions,
        )

    def _choose(self, result: str, candidates: tuple[_Block, ...]) -> list[_Block] | Missing:
        """The candidate blocks that spell ``result``, or what is missing."""
        pool = [b for b in candidates if b.symbol is not None]
        need, have = Counter(result), Counter(b.symbol for b in pool)
        for symbol, count in need.items():
            if have[symbol] < count:
                unread = [b for b in candidates if b.symbol is None]
                maybe = sum(b.may_be(symbol) for b in unread)
                what = (
                    f"it needs {count} block(s) {symbol!r} and the candidates have {have[symbol]}"
                )
                if maybe:
                    what += f"; {maybe} {_UNREAD}"
                elif unread:
                    what += f"; {len(unread)} unread, which the reader rules out as {symbol!r}"
                return Missing(what, maybe_unread=maybe > 0)
        chosen: list[_Block] = []
        for symbol in result:
            block = next(b for b in pool if b.symbol == symbol and b not in chosen)
            chosen.append(block)
        return chosen

    def _decide_checked(self, request: PlanRequest) -> tuple[Plan, Validation]:
        event = request.event
        plan = self.decide(event.object_map)
        repeated = repeated_undo(plan, event.object_map, request.payload.history)
        if repeated is not None:
            entry, symbol = repeated
            log.info(
                "not repeating an undone assist",
                event_id=request.event_id,
                symbol=symbol,
                expression=entry.expression,
                undone_at=entry.event_id,
            )
            plan = undone_wait(entry, symbol, plan)
        validation = validate_plan(
            plan, event.object_map, limits=self.limits, ground_check=self.ground_check
        )
        return plan, validation

    async def plan(self, request: PlanRequest) -> PlanResult:
        start = time.monotonic()
        try:
            # Off the event loop: validation grounds the plan (inverse kinematics, ~15 ms).
            plan, validation = await asyncio.to_thread(self._decide_checked, request)
            answer = plan.model_dump_json()
            accepted, reason = (
                validation.plan,
                (None if validation.ok else f"invalid plan: {validation.reason}"),
            )
        except Exception as exc:  # the planner stage never raises: a bug becomes a rejection
            log.exception("rules planner failed", event_id=request.event_id)
            answer, accepted, reason = None, None, f"planner error: {type(exc).__name__}: {exc}"
        result = PlanResult.for_request(
            self.name,
            request,
            accepted,
            reason,
            prompt_version=None,
            latency_s=time.monotonic() - start,
            raw_answer=answer,
            request_record={"planner": self.name, "mode": request.mode},
            response_record={"kind": "answer", "planner": self.name, "answer": answer},
        )
        log.info(
            "planned",
            event_id=request.event_id,
            planner=self.name,
            outcome=result.outcome,
            goal=accepted.goal if accepted else None,
            rejection_reason=reason,
        )
        return result


def _wait(code: WaitCode, reason: str, row: str) -> Plan:
    return Plan(
        reasoning=f"The work area reads {row!r}." if row else "The work area is empty.",
        goal=f"complete {row}" if row else "none",
        actions=[WaitAction(type="wait", code=code, reason=reason)],
    )
