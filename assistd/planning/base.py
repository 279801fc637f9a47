"""What every planner takes and returns, and the :class:`Planner` interface.

A planner turns one :class:`PlanRequest` (the event, the mode, and the encoded payload the
model would see) into one :class:`PlanResult`: a validated :class:`~assistd.types.Plan`, or
the exact reason it was rejected. ``Planner.plan`` never raises for a planning failure — a
timeout, a refusal, an off-contract answer all become a recorded rejection and the robot
waits — only cancellation propagates.

The payload. The perception stage (``assistd/planning/payload.py``) fills a
:class:`PlannerPayload`: JPEG images under fixed labels, and every object ID with its image
anchor. The labels are:

``pre``          I⁻, the last stable frame before the interaction (unmarked)
``post_marked``  I⁺ with every object's ID drawn at its anchor (what IDs refer to)
``clip_NN``      always-on: the sampled frames, oldest first (``clip_00``, ``clip_01``…)

Which images a mode shows (:func:`mode_images`): ``proposed`` pre then post_marked;
``post_only`` and ``request_driven`` post_marked only; ``always_on`` the clip frames then
post_marked, the current state the IDs refer to (a payload may leave out the clip frame that
*is* I⁺, so it is not sent twice).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, get_args

from assistd.planning.history import AssistHistory
from assistd.types import DecisionStatus, Event, Outcome, Plan, WaitAction

Mode = Literal["proposed", "post_only", "always_on", "request_driven"]
MODES: tuple[Mode, ...] = get_args(Mode)
PlanOutcome = Literal["act", "wait", "rejected"]

PRE = "pre"
POST_MARKED = "post_marked"
CLIP_PREFIX = "clip_"
JPEG_MAGIC = b"\xff\xd8\xff"


@dataclass(frozen=True, slots=True)
class PayloadObject:
    """One object as the model is told about it: its ID and where its mark is drawn."""

    id: int
    anchor: tuple[float, float]
    """(u, v) pixels in the marked image."""

    def as_json(self) -> dict[str, Any]:
        return {"id": self.id, "anchor": [round(self.anchor[0]), round(self.anchor[1])]}


@dataclass(frozen=True, slots=True)
class FailedAttempt:
    """What a re-plan is told: the plan executed for this interaction, and what verification
    saw afterwards (the paper: "failures trigger re-planning", §III-B)."""

    event_id: str
    plan: Plan
    outcome: Outcome

    def describe(self) -> tuple[str, str]:
        """(the executed actions as JSON, the verification's finding) for a prompt."""
        actions = json.dumps([a.model_dump(mode="json") for a in self.plan.actions])
        label = self.outcome.failure or "failed"
        return actions, f"{label}: {self.outcome.detail}" if self.outcome.detail else label


@dataclass(frozen=True, slots=True)
class PlannerPayload:
    """The encoded event payload E: labelled JPEG images and the ID list."""

    images: tuple[tuple[str, bytes], ...]
    """(label, JPEG bytes), labels as in the module docstring."""
    objects: tuple[PayloadObject, ...]
    failed: FailedAttempt | None = None
    """Set for a re-plan: the plan executed for this interaction and what verification saw
    (told to the model, recorded in the event folder)."""
    history: AssistHistory | None = None
    """The robot's recent assists and what the person undid (:mod:`assistd.planning.history`),
    when the assist memory is on: told to the model, honoured by the undo policy, recorded in
    the event folder."""

    def image(self, label: str) -> bytes | None:
        return next((data for name, data in self.images if name == label), None)

    def labels(self) -> list[str]:
        return [name for name, _ in self.images]


class PayloadError(ValueError):
    """The payload cannot serve the requested mode (a missing or non-JPEG image)."""


def mode_images(mode: Mode, payload: PlannerPayload) -> list[tuple[str, bytes]]:
    """The images ``mode`` shows the model, in order; PayloadError names what is missing."""
    post = payload.image(POST_MARKED)
    if post is None:
        raise PayloadError(f"the payload has no {POST_MARKED!r} image (has {payload.labels()})")
    if mode == "proposed":
        pre = payload.image(PRE)
        if pre is None:
            raise PayloadError("mode 'proposed' needs the pre-event image 'pre'")
        chosen = [(PRE, pre), (POST_MARKED, post)]
    elif mode == "always_on":
        clip = sorted((n, d) for n, d in payload.images if n.startswith(CLIP_PREFIX))
        chosen = [*clip, (POST_MARKED, post)]
    else:
        chosen = [(POST_MARKED, post)]
    for label, data in chosen:
        if not data.startswith(JPEG_MAGIC):
            raise PayloadError(f"image {label!r} is not a JPEG ({len(data)} bytes)")
    return chosen


@dataclass(frozen=True)
class PlanRequest:
    """One decision to make."""

    event: Event
    mode: Mode
    payload: PlannerPayload

    @property
    def event_id(self) -> str:
        return self.event.event_id


@dataclass(frozen=True, slots=True)
class CallRecord:
    """One HTTP call to the model: what came back and what it cost."""

    turn: int
    """0 for the first question, 1 for the re-ask."""
    attempt: int
    """0 for the first try of a turn, then one per retry."""
    latency_s: float
    status: int | None = None
    """HTTP status; None when no response arrived (timeout, connection error)."""
    error: str | None = None
    """``timeout``, ``connect``, ``transport`` or an HTTP error summary."""
    finish_reason: str | None = None
    prompt_tokens: int = 0
    completion_tokens: int = 0
    retry_after_s: float | None = None
    backoff_s: float = 0.0
    """Time slept after this call before the next one."""

    def as_json(self) -> dict[str, Any]:
        return {
            "turn": self.turn,
            "attempt": self.attempt,
            "latency_s": round(self.latency_s, 6),
            "status": self.status,
            "error": self.error,
            "finish_reason": self.finish_reason,
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "retry_after_s": self.retry_after_s,
            "backoff_s": round(self.backoff_s, 6),
        }


@dataclass(frozen=True)
class PlanResult:
    """The planner's answer for one request, with everything the session records."""

    planner: str
    mode: Mode
    event_id: str
    plan: Plan | None
    rejection_reason: str | None
    prompt_version: str | None = None
    latency_s: float = 0.0
    calls: tuple[CallRecord, ...] = ()
    raw_answer: str | None = None
    """The last answer text as the model (or planner) gave it, before validation."""
    request_record: dict[str, Any] = field(default_factory=dict)
    """The request(s) sent, images elided to their size and digest: ``request.json``."""
    response_record: dict[str, Any] = field(default_factory=dict)
    """Every raw response, enough for :mod:`assistd.planning.replay`: ``response.json``."""

    @classmethod
    def for_request(
        cls,
        planner: str,
        request: PlanRequest,
        plan: Plan | None,
        rejection_reason: str | None,
        **recorded: Any,
    ) -> PlanResult:
        """``planner``'s answer for ``request`` (its mode and event id): the plan or the
        rejection reason, with the other fields (``latency_s``, ``calls``, ...) by keyword."""
        return cls(
            planner=planner,
            mode=request.mode,
            event_id=request.event_id,
            plan=plan,
            rejection_reason=rejection_reason,
            **recorded,
        )

    def __post_init__(self) -> None:
        if (self.plan is None) == (self.rejection_reason is None):
            raise ValueError("a PlanResult has either a plan or a rejection reason")
        if not math.isfinite(self.latency_s):
            raise ValueError("latency_s must be finite")

    @property
    def ok(self) -> bool:
        return self.plan is not None

    @property
    def planner_calls(self) -> int:
        return len(self.calls)

    @property
    def prompt_tokens(self) -> int:
        return sum(c.prompt_tokens for c in self.calls)

    @property
    def completion_tokens(self) -> int:
        return sum(c.completion_tokens for c in self.calls)

    @property
    def is_wait(self) -> bool:
        return self.plan is not None and all(isinstance(a, WaitAction) for a in self.plan.actions)

    @property
    def outcome(self) -> PlanOutcome:
        """``act`` (a validated plan that moves: the controller executes it), ``wait`` or
        ``rejected`` (both final: the robot does not move)."""
        if self.plan is None:
            return "rejected"
        return "wait" if self.is_wait else "act"

    @property
    def final_status(self) -> DecisionStatus | None:
        """The Decision status when planning alone settles it (wait, rejection), else None:
        the controller's execution decides between EXECUTED and FAILED."""
        return {"rejected": DecisionStatus.REJECTED, "wait": DecisionStatus.WAITED}.get(
            self.outcome
        )

    def decision_fields(self) -> dict[str, Any]:
        """The :class:`~assistd.types.Decision` fields planning knows (status is the
        controller's to finalise for plans that act)."""
        return {
            "event_id": self.event_id,
            "mode": self.mode,
            "planner": self.planner,
            "planner_calls": self.planner_calls,
            "rejection_reason": self.rejection_reason,
            "goal": self.plan.goal if self.plan else None,
            "actions": list(self.plan.actions) if self.plan else [],
            "latency_s": round(self.latency_s, 6),
            "prompt_version": self.prompt_version,
        }

    def plan_record(self) -> dict[str, Any]:
        """``plan.json``: the validated plan or the rejection, with the call totals."""
        return {
            "event_id": self.event_id,
            "planner": self.planner,
            "mode": self.mode,
            "prompt_version": self.prompt_version,
            "outcome": self.outcome,
            "plan": self.plan.model_dump(mode="json") if self.plan else None,
            "rejection_reason": self.rejection_reason,
            "planner_calls": self.planner_calls,
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "latency_s": round(self.latency_s, 6),
            "calls": [c.as_json() for c in self.calls],
        }


class Planner(Protocol):
    """A planner: one implementation per module (vlm_planner, rules, replay)."""

    @property
    def name(self) -> str: ...

    async def plan(self, request: PlanRequest) -> PlanResult:
        """Decide for one event; never raises except on cancellation."""
        ...

    async def aclose(self) -> None:
        """Release connections; the planner is not used after this."""
        ...
