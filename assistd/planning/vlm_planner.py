"""The VLM planner: prompts + the chat client + local validation, within one deadline.

One decision: the mode picks the payload's images, the prompts turn them and the ID list into
messages, the client asks the model, and the answer is checked locally. An answer that cannot
be used — cut off at ``max_tokens`` (``finish_reason=length``), larger than
``max_response_bytes``, a refusal, empty, not JSON (nested too deeply included), or off the
contract — gets at most ``max_reasks`` (one) follow-up that quotes the problem; if
that fails too, the decision is rejected with the exact reason and the robot waits. A provider
content filter is final (asking again would not change it). Nothing here raises: every
failure, including a bug, becomes a recorded rejection; only cancellation propagates.
"""

from __future__ import annotations

import asyncio
import random
import secrets
import time
from dataclasses import dataclass, field
from typing import Any

import httpx
from pydantic import SecretStr

from assistd.config import PlannerConfig
from assistd.logs import get_logger
from assistd.planning.base import (
    MODES,
    CallRecord,
    PayloadError,
    PlannerPayload,
    PlanRequest,
    PlanResult,
    mode_images,
)
from assistd.planning.contract import plan_json_schema
from assistd.planning.prompts import PromptSet, elide_images
from assistd.planning.undo_policy import enforce_undo_policy
from assistd.planning.validate import (
    GroundCheck,
    Limits,
    validate_plan,
    with_legacy_wait_codes,
)
from assistd.planning.vlm import ChatClient, ChatReply, Clock, Sleep, keep_text

log = get_logger("assistd.planning.vlm_planner")

DEADLINE_GRACE_S = 0.5
"""Slack of the last-resort guard over ``deadline_s`` (the client already stays inside it)."""


@dataclass
class _Decision:
    """One decision: what it answers, and what it has done so far, kept outside the coroutine
    so that even the last-resort guard (deadline, unexpected error) can record every call made."""

    request: PlanRequest
    start: float
    seed: int
    version: str | None
    calls: list[CallRecord] = field(default_factory=list)
    exchanges: list[dict[str, Any]] = field(default_factory=list)
    requests: list[dict[str, Any]] = field(default_factory=list)
    raw_answer: str | None = None


def _raw_answer(reply: ChatReply) -> str | None:
    """The answer's text as the records keep it: at most ``RECORD_BODY_CHARS``, with a note
    of the full size when it was cut (an answer is the model's, so it may be huge)."""
    text = reply.content if reply.content is not None else reply.refusal
    if text is None:
        return None
    kept, note = keep_text(text)
    return kept if note is None else f"{kept}… [{note}]"


def _problem(reply: ChatReply) -> tuple[str | None, bool]:
    """(why the reply cannot be used before validation, whether a re-ask may help)."""
    if reply.problem is not None:
        return reply.problem, True
    if reply.finish_reason == "content_filter":
        return "the provider's content filter stopped the answer", False
    if reply.refusal is not None:
        return f"the model refused: {reply.refusal[:200]}", True
    if reply.finish_reason == "length":
        return "the answer was cut off at max_tokens (finish_reason=length)", True
    if reply.content is None or not reply.content.strip():
        return "the answer is empty", True
    return None, True


def _check_objects(payload: PlannerPayload, request: PlanRequest) -> None:
    listed = {o.id for o in payload.objects}
    mapped = set(request.event.object_map.ids())
    if listed != mapped:
        # Validation is against T⁺ whatever the model was shown; a mismatch is a pipeline bug
        # worth seeing, not a reason to refuse to plan.
        log.warning(
            "payload IDs differ from the object map",
            event_id=request.event_id,
            only_in_payload=sorted(listed - mapped),
            only_in_map=sorted(mapped - listed),
        )


class VlmPlanner:
    """Plans with any OpenAI-compatible VLM endpoint."""

    def __init__(
        self,
        config: PlannerConfig,
        api_key: SecretStr | None,
        *,
        prompts: PromptSet | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        sleep: Sleep = asyncio.sleep,
        clock: Clock = time.monotonic,
        seed: int | None = None,
        ground_check: GroundCheck | None = None,
        name: str = "vlm",
        legacy_waits: bool = False,
    ) -> None:
        self.config = config
        self.prompts = prompts or PromptSet.load(config.prompts_dir)
        self.client = ChatClient(config, api_key, transport=transport, sleep=sleep, clock=clock)
        self.limits = Limits(max_actions=config.max_actions)
        self.ground_check = ground_check
        self._clock = clock
        self._seed = seed
        self._name = name
        self._legacy_waits = legacy_waits
        """Replaying answers recorded before waits had a code: infer it from the text."""

    @property
    def name(self) -> str:
        return self._name

    def __str__(self) -> str:
        return f"VlmPlanner({self.client})"

    async def aclose(self) -> None:
        await self.client.aclose()

    async def plan(self, request: PlanRequest) -> PlanResult:
        decision = _Decision(
            request,
            start=self._clock(),
            seed=self._seed if self._seed is not None else secrets.randbits(32),
            version=self.prompts.version(request.mode) if request.mode in MODES else None,
        )
        try:
            result = await asyncio.wait_for(
                self._decide(decision), timeout=self.config.deadline_s + DEADLINE_GRACE_S
            )
        except asyncio.TimeoutError:
            reason = f"the decision deadline ({self.config.deadline_s:g} s) passed"
            result = self._result(decision, None, reason)
        except Exception as exc:  # the planner stage never raises: a bug becomes a rejection
            log.exception("planner failed", event_id=request.event_id, planner=self.name)
            reason = f"planner error: {type(exc).__name__}: {exc}"
            result = self._result(decision, None, reason)
        # After validation, whatever the model was told: an undone assist is not repeated.
        result = enforce_undo_policy(result, request)
        log.info(
            "planned",
            event_id=request.event_id,
            planner=self.name,
            mode=request.mode,
            outcome=result.outcome,
            rejection_reason=result.rejection_reason,
            calls=result.planner_calls,
            prompt_tokens=result.prompt_tokens,
            completion_tokens=result.completion_tokens,
            latency_s=round(result.latency_s, 3),
        )
        return result

    async def _decide(self, decision: _Decision) -> PlanResult:
        def finish(plan: Any, reason: str | None) -> PlanResult:
            return self._result(decision, plan, reason)

        request = decision.request
        try:
            images = mode_images(request.mode, request.payload)
        except PayloadError as exc:
            return finish(None, f"payload: {exc}")
        _check_objects(request.payload, request)
        detail = self.config.image_detail if self.config.provider == "openai" else None
        failed = request.payload.failed.describe() if request.payload.failed else None
        history = request.payload.history
        messages = self.prompts.messages(
            request.mode,
            images,
            request.payload.objects,
            image_detail=detail,
            failed=failed,
            history=history.text() if history is not None and history.tell_model else "",
        )
        schema = plan_json_schema()
        deadline = decision.start + self.config.deadline_s
        rng = random.Random(decision.seed)
        reasks_left = self.config.max_reasks
        turn = 0
        while True:
            body = self.client.request_body(messages, schema)
            decision.requests.append(elide_images(body))
            outcome = await self.client.complete(body, deadline=deadline, turn=turn, rng=rng)
            decision.calls.extend(outcome.calls)
            decision.exchanges.extend(outcome.exchanges)
            if outcome.reply is None:
                return finish(None, f"model call failed: {outcome.failure}")
            reply = outcome.reply
            decision.raw_answer = _raw_answer(reply)
            problem, may_reask = _problem(reply)
            if problem is None:
                # Off the event loop: validation grounds the plan (inverse kinematics).
                content = reply.content or ""
                answer = legacy_answer(content, request.event_id) if self._legacy_waits else content
                validation = await asyncio.to_thread(
                    validate_plan,
                    answer,
                    request.event.object_map,
                    limits=self.limits,
                    ground_check=self.ground_check,
                )
                if validation.ok:
                    return finish(validation.plan, None)
                problem = f"invalid plan: {validation.reason}"
            suffix = " (after a re-ask)" if turn else ""
            if not may_reask or reasks_left <= 0 or deadline - self._clock() <= 0:
                return finish(None, problem + suffix)
            log.info("re-asking the model", event_id=request.event_id, problem=problem)
            reasks_left -= 1
            turn += 1
            messages = self.prompts.reask(messages, reply.content, problem)

    def _result(self, decision: _Decision, plan: Any, reason: str | None) -> PlanResult:
        cfg, request, version = self.config, decision.request, decision.version
        return PlanResult.for_request(
            self.name,
            request,
            plan,
            reason,
            prompt_version=version,
            latency_s=max(0.0, self._clock() - decision.start),
            calls=tuple(decision.calls),
            raw_answer=decision.raw_answer,
            request_record={
                "planner": self.name,
                "endpoint": self.client.url,
                "provider": cfg.provider,
                "model": cfg.model,
                "mode": request.mode,
                "prompt_version": version,
                "requests": list(decision.requests),
            },
            response_record={
                "kind": "vlm",
                "planner": self.name,
                "mode": request.mode,
                "prompt_version": version,
                "seed": decision.seed,
                "config": cfg.model_dump(mode="json"),
                "exchanges": list(decision.exchanges),
            },
        )


def legacy_answer(answer: str, event_id: str) -> str | dict[str, Any]:
    """``answer`` as replay validates a recorded one: waits without a code get one inferred."""
    upgraded, inferred = with_legacy_wait_codes(answer)
    if inferred:
        log.warning("wait code inferred from a recorded answer's text", event_id=event_id)
    return upgraded
