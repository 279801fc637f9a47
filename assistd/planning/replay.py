"""The replay planner: answers from a recorded session, so a session re-runs without a model.

Each event of a session keeps its planner's raw record (``events/<event_id>/response.json``,
written by :func:`assistd.session.event_dir.write_plan_records`). Replaying an event:

* a VLM record is played back *through the VLM planner itself*: its HTTP responses (status,
  ``Retry-After``, body bytes, timeouts) are served in order by an ``httpx.MockTransport``,
  the clock is virtual — each call starts when the recorded one did (relative to the
  deadline) and takes its recorded latency, backoffs are slept virtually — and the backoff
  jitter uses the recorded seed. The retry, re-ask and deadline
  decisions, and so the plan or the rejection, come out as they did, with the same planner
  config (taken from the record) and the current prompts;
* any other record (the rules planner) holds the answer text, which is validated again
  against the event's object map.

If the replayed planner asks for a call the recording does not have (a changed config or
prompt), the transport answers with a connection error and the decision is rejected with a
reason that says the replay diverged.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from assistd.config import PlannerConfig
from assistd.errors import SessionError
from assistd.logs import get_logger
from assistd.planning.base import PlanRequest, PlanResult
from assistd.planning.prompts import PromptSet
from assistd.planning.undo_policy import enforce_undo_policy
from assistd.planning.validate import GroundCheck, Limits, validate_plan
from assistd.planning.vlm_planner import VlmPlanner, legacy_answer

log = get_logger("assistd.planning.replay")

RESPONSE_FILE = "response.json"
EVENTS_DIR = "events"

RecordLookup = Callable[[str, int], "dict[str, Any] | None"]
"""(event_id, index of the request in this run) → the recorded response record."""


class VirtualClock:
    """A monotonic clock that only moves when told to: replays take no real time.

    ``wake_at``, when set, is the earliest time the next sleep ends: a recorded backoff that
    overslept past the deadline (a loaded machine) ends past it in the replay too."""

    def __init__(self) -> None:
        self.now = 0.0
        self.wake_at: float | None = None

    def __call__(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)
        if self.wake_at is not None:
            self.now, self.wake_at = max(self.now, self.wake_at), None


class _Playback:
    """Serves recorded exchanges, in order, as an httpx transport handler."""

    def __init__(
        self, exchanges: list[dict[str, Any]], clock: VirtualClock, deadline_s: float
    ) -> None:
        self._exchanges = list(exchanges)
        self._clock = clock
        self._deadline_s = deadline_s
        self.served = 0

    def __call__(self, request: httpx.Request) -> httpx.Response:
        if self.served >= len(self._exchanges):
            raise httpx.ConnectError(
                f"replay diverged: the recording has only {len(self._exchanges)} call(s)",
                request=request,
            )
        exchange = self._exchanges[self.served]
        self.served += 1
        # The call started when the recorded run had ``remaining_s`` left of its deadline:
        # catch the virtual clock up (it missed the time spent between calls), then let the
        # call take its recorded time.
        remaining = exchange.get("remaining_s")
        if isinstance(remaining, int | float):
            self._clock.now = max(self._clock.now, self._deadline_s - float(remaining))
        self._clock.now += float(exchange.get("latency_s") or 0.0)
        if exchange.get("deadline_passed_after"):
            self._clock.wake_at = self._deadline_s
        error = str(exchange.get("error") or "")
        status = exchange.get("status")
        if status is None:
            if error.startswith("timeout"):
                raise httpx.ReadTimeout("recorded timeout", request=request)
            if error.startswith("connect"):
                raise httpx.ConnectError("recorded connection error", request=request)
            raise httpx.RemoteProtocolError("recorded transport error", request=request)
        body = exchange.get("body")
        return httpx.Response(
            int(status),
            headers=dict(exchange.get("headers") or {}),
            content=(body or "").encode("utf-8"),
            request=request,
        )


def load_record(path: Path) -> dict[str, Any] | None:
    """A ``response.json``, or None when there is none; SessionError when it is broken."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SessionError(f"{path}: unreadable planner record: {exc}") from exc
    except RecursionError:
        raise SessionError(f"{path}: unreadable planner record: nested too deeply") from None
    if not isinstance(data, dict) or data.get("kind") not in ("vlm", "answer"):
        raise SessionError(f"{path}: not a planner record (no kind 'vlm' or 'answer')")
    return data


def session_lookup(session_dir: Path) -> RecordLookup:
    """Records of a session by event ID, else by order (a re-run may number events anew)."""
    events = session_dir / EVENTS_DIR
    if not events.is_dir():
        raise SessionError(f"{session_dir}: not a session directory (no {EVENTS_DIR}/)")
    recorded = sorted(p.parent.name for p in events.glob(f"*/{RESPONSE_FILE}"))

    def lookup(event_id: str, index: int) -> dict[str, Any] | None:
        record = load_record(events / event_id / RESPONSE_FILE)
        if record is None and index < len(recorded):
            record = load_record(events / recorded[index] / RESPONSE_FILE)
        return record

    return lookup


def event_dir_lookup(event_dir: Path) -> RecordLookup:
    """The one record of an event directory, whatever the event is called now."""

    def lookup(event_id: str, index: int) -> dict[str, Any] | None:
        return load_record(event_dir / RESPONSE_FILE)

    return lookup


class ReplayPlanner:
    """Re-plans from recorded planner records (see the module docstring)."""

    def __init__(
        self,
        lookup: RecordLookup,
        *,
        prompts: PromptSet | None = None,
        ground_check: GroundCheck | None = None,
        source: str = "",
    ) -> None:
        self._lookup = lookup
        self._prompts = prompts
        self.ground_check = ground_check
        self.source = source
        self._index = 0

    @classmethod
    def from_session(cls, session_dir: Path, **kwargs: Any) -> ReplayPlanner:
        return cls(session_lookup(session_dir), source=str(session_dir), **kwargs)

    @classmethod
    def from_event_dir(cls, event_dir: Path, **kwargs: Any) -> ReplayPlanner:
        return cls(event_dir_lookup(event_dir), source=str(event_dir), **kwargs)

    @property
    def name(self) -> str:
        return "replay"

    async def aclose(self) -> None:
        return None

    def _reject(self, request: PlanRequest, reason: str) -> PlanResult:
        return PlanResult.for_request(self.name, request, None, reason)

    async def plan(self, request: PlanRequest) -> PlanResult:
        index, self._index = self._index, self._index + 1
        try:
            record = self._lookup(request.event_id, index)
            if record is None:
                return self._reject(
                    request, f"replay: no recorded planner answer for event {request.event_id}"
                )
            if record["kind"] == "vlm":
                return await self._replay_vlm(request, record)
            return enforce_undo_policy(self._replay_answer(request, record), request)
        except Exception as exc:  # the planner stage never raises: a bug becomes a rejection
            log.exception("replay failed", event_id=request.event_id, source=self.source)
            return self._reject(request, f"replay error: {type(exc).__name__}: {exc}")

    def _replay_answer(self, request: PlanRequest, record: dict[str, Any]) -> PlanResult:
        answer = record.get("answer")
        if not isinstance(answer, str):
            reason = "replay: the recorded planner gave no answer"
            return self._reject(request, reason)
        validation = validate_plan(
            legacy_answer(answer, request.event_id),
            request.event.object_map,
            limits=Limits(),
            ground_check=self.ground_check,
        )
        return PlanResult.for_request(
            self.name,
            request,
            validation.plan,
            None if validation.ok else f"invalid plan: {validation.reason}",
            raw_answer=answer,
            request_record={"planner": self.name, "source": self.source},
            response_record=dict(record),
        )

    async def _replay_vlm(self, request: PlanRequest, record: dict[str, Any]) -> PlanResult:
        config = PlannerConfig.model_validate(record["config"])
        clock = VirtualClock()
        playback = _Playback(list(record.get("exchanges") or []), clock, config.deadline_s)
        planner = VlmPlanner(
            config,
            None,
            prompts=self._prompts,
            transport=httpx.MockTransport(playback),
            sleep=clock.sleep,
            clock=clock,
            seed=int(record["seed"]),
            ground_check=self.ground_check,
            name=self.name,
            legacy_waits=True,
        )
        try:
            result = await planner.plan(request)
        finally:
            await planner.aclose()
        if record.get("prompt_version") != result.prompt_version:
            log.warning(
                "replaying with different prompts",
                event_id=request.event_id,
                recorded=record.get("prompt_version"),
                current=result.prompt_version,
            )
        if playback.served != len(record.get("exchanges") or []):
            log.warning(
                "replay diverged: not every recorded call was used",
                event_id=request.event_id,
                served=playback.served,
                recorded=len(record.get("exchanges") or []),
            )
        return result
