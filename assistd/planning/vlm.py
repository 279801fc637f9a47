"""An OpenAI-compatible chat-completions client on ``httpx.AsyncClient``.

One :meth:`ChatClient.complete` is one question to the model, made within the decision's
deadline: it posts ``{base_url}/chat/completions`` with the API key as a Bearer token and
retries, with exponential backoff and jitter, what is worth retrying — timeouts, connection
errors, HTTP 429 (waiting at least its ``Retry-After``) and 5xx. A 4xx other than 429 is not
retried: the request itself is wrong (bad key, unknown model) and will not get better.

Every answer is bounded: the body is read incrementally, at most ``max_response_bytes``
(a declared ``Content-Length`` over it is not read at all), and the deadline covers reading
it. A larger HTTP 200 is an unusable answer (the planner may re-ask once); the records keep
at most :data:`RECORD_BODY_CHARS` of any body, with a ``body_note`` saying what was cut.
Structured output is requested per provider preset (:func:`structured_output_fields`);
whatever a provider's decoder does with the schema, the answer is validated locally
(:mod:`assistd.planning.validate`).

The key is only ever in the ``Authorization`` header. It is never logged, and it is scrubbed
from every response body kept for the session (providers quote a wrong key back in errors).

One module of over 400 lines on purpose: the request, its retries and the bounded reading of
the answer are one exchange with the endpoint, and what it records is what the replay planner
plays back, so they are read and changed together.
"""

from __future__ import annotations

import asyncio
import dataclasses
import email.utils
import json
import math
import random
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
from pydantic import SecretStr

from assistd.config import PlannerConfig
from assistd.logs import get_logger, scrub
from assistd.planning.base import CallRecord
from assistd.planning.contract import SCHEMA_NAME

log = get_logger("assistd.planning.vlm")

Sleep = Callable[[float], Awaitable[None]]
Clock = Callable[[], float]

_RETRY_STATUSES = frozenset({429, 500, 502, 503, 504})
_KEPT_HEADERS = ("retry-after", "content-type", "x-request-id")
_ERROR_PREVIEW = 200
_UNFRAMED_HEADERS = frozenset({"content-encoding", "content-length", "transfer-encoding"})
"""Headers that describe the body as it travelled, not the decoded bytes kept of it."""

RECORD_BODY_CHARS = 65_536
"""Most characters of a response body kept in the session's records (``response.json``);
the rest is cut off and ``body_note`` says how much there was."""


@dataclass(frozen=True, slots=True)
class ChatReply:
    """The first choice of a successful (HTTP 200) completion, or — with ``problem`` set —
    an HTTP 200 whose answer cannot be used at all (larger than ``max_response_bytes``)."""

    content: str | None
    refusal: str | None
    finish_reason: str | None
    problem: str | None = None


def keep_text(text: str, limit: int = RECORD_BODY_CHARS) -> tuple[str, str | None]:
    """``text`` cut to ``limit`` characters for the records, and a note when it was cut."""
    if len(text) <= limit:
        return text, None
    return text[:limit], f"the first {limit} of {len(text)} characters are kept"


@dataclass
class ChatOutcome:
    """The result of one question: a reply, or why there is none (after any retries)."""

    reply: ChatReply | None = None
    failure: str | None = None
    calls: list[CallRecord] = field(default_factory=list)
    exchanges: list[dict[str, Any]] = field(default_factory=list)
    """Per call: status, kept headers, the raw body text (key scrubbed), error, latency —
    what :mod:`assistd.planning.replay` plays back."""


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or an HTTP date)."""
    if value is None:
        return None
    text = value.strip()
    try:
        seconds = float(text)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(text)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - (time.time() if now is None else now)
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)


def structured_output_fields(provider: str, schema: dict[str, Any]) -> dict[str, Any]:
    """The request fields that ask ``provider`` for output following ``schema``.

    ``openai``  ``response_format: {type: json_schema, json_schema: {name, strict: true,
                schema}}``; ``strict`` is OpenAI's flag and is sent to OpenAI only
    ``vllm``    ``structured_outputs: {json: schema}``, vLLM's current field (the older
                ``guided_json`` was removed in v0.12)
    ``ollama``  ``response_format`` json_schema: Ollama's OpenAI-compatible endpoint maps it
                onto its native ``format`` (grammar-constrained decoding, Ollama ≥ 0.5)
    ``gemini``  ``response_format`` json_schema on Gemini's OpenAI-compatible endpoint
                (``https://generativelanguage.googleapis.com/v1beta/openai``)
    ``none``    nothing: the schema is in the system prompt only
    """
    if provider == "openai":
        return {
            "response_format": {
                "type": "json_schema",
                "json_schema": {"name": SCHEMA_NAME, "strict": True, "schema": schema},
            }
        }
    if provider == "vllm":
        return {"structured_outputs": {"json": schema}}
    if provider in ("ollama", "gemini"):
        return {
            "response_format": {
                "type": "json_schema",
                "json_schema": {"name": SCHEMA_NAME, "schema": schema},
            }
        }
    return {}


def _int(value: Any) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) else 0


def _parse_reply(body: Any) -> ChatReply:
    """The first choice of a completion body; ValueError when it is not one."""
    if not isinstance(body, dict):
        raise ValueError("the response body is not a JSON object")
    choices = body.get("choices")
    if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
        raise ValueError("the response has no choices")
    choice = choices[0]
    message = choice.get("message")
    if not isinstance(message, dict):
        raise ValueError("the first choice has no message")
    content = message.get("content")
    refusal = message.get("refusal")
    finish = choice.get("finish_reason")
    return ChatReply(
        content=content if isinstance(content, str) else None,
        refusal=refusal if isinstance(refusal, str) and refusal.strip() else None,
        finish_reason=finish if isinstance(finish, str) else None,
    )


class ChatClient:
    """Chat completions against one OpenAI-compatible endpoint; reuse it across decisions."""

    def __init__(
        self,
        config: PlannerConfig,
        api_key: SecretStr | None,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        sleep: Sleep = asyncio.sleep,
        clock: Clock = time.monotonic,
    ) -> None:
        self.config = config
        self.url = config.base_url.rstrip("/") + "/chat/completions"
        self._key = api_key.get_secret_value() if api_key is not None else ""
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        # No redirects: a redirect to another host would carry the Bearer key along.
        # Proxy and CA settings come from the environment (HTTPS_PROXY, SSL_CERT_FILE).
        self._client = httpx.AsyncClient(
            headers=headers, transport=transport, follow_redirects=False
        )
        self._sleep = sleep
        self._clock = clock

    def __str__(self) -> str:
        return f"ChatClient({self.url}, {self.config.provider}, {self.config.model})"

    async def aclose(self) -> None:
        await self._client.aclose()

    def scrub(self, text: str) -> str:
        """``text`` with the API key (and every registered secret) removed, in any form it
        takes: :func:`assistd.logs.scrub`, the one scrub (response bodies go to disk)."""
        return str(scrub(text, (self._key,)))

    def request_body(
        self, messages: list[dict[str, Any]], schema: dict[str, Any]
    ) -> dict[str, Any]:
        cfg = self.config
        body: dict[str, Any] = {
            "model": cfg.model,
            "messages": messages,
            "temperature": cfg.temperature,
        }
        # OpenAI's current name for the output budget; the other servers take max_tokens.
        body["max_completion_tokens" if cfg.provider == "openai" else "max_tokens"] = cfg.max_tokens
        body.update(structured_output_fields(cfg.provider, schema))
        return body

    def _timeout(self, remaining: float) -> httpx.Timeout:
        cfg = self.config
        return httpx.Timeout(
            connect=min(cfg.connect_timeout_s, remaining),
            read=min(cfg.read_timeout_s, remaining),
            write=min(cfg.read_timeout_s, remaining),
            pool=min(cfg.connect_timeout_s, remaining),
        )

    def _backoff(self, attempt: int, rng: random.Random) -> float:
        cfg = self.config
        delay = min(cfg.retry_backoff_max_s, cfg.retry_backoff_s * 2.0**attempt)
        # "Equal jitter": at least half the delay, so retries never bunch up at zero.
        return delay * (0.5 + 0.5 * rng.random())

    async def complete(
        self, body: dict[str, Any], *, deadline: float, turn: int, rng: random.Random
    ) -> ChatOutcome:
        """Ask once (with retries) before the monotonic ``deadline``; never raises for a
        network or server failure: it is described in ``ChatOutcome.failure``."""
        payload = json.dumps(body, ensure_ascii=False).encode("utf-8")
        outcome = ChatOutcome()
        attempts = self.config.max_retries + 1
        for attempt in range(attempts):
            remaining = deadline - self._clock()
            if remaining <= 0:
                if outcome.exchanges:  # the backoff after it ran out the deadline (a replay
                    outcome.exchanges[-1]["deadline_passed_after"] = True  # cannot tell)
                outcome.failure = self._give_up(outcome, "the decision deadline passed")
                return outcome
            record, exchange, reply, retryable = await self._attempt(
                payload, turn, attempt, remaining
            )
            outcome.exchanges.append(exchange)
            if reply is not None:
                outcome.calls.append(record)
                outcome.reply = reply
                return outcome
            reason = str(exchange["error"])
            if not retryable:
                outcome.calls.append(record)
                outcome.failure = reason
                return outcome
            if attempt + 1 == attempts:
                outcome.calls.append(record)
                outcome.failure = f"{reason}; gave up after {attempts} attempts"
                return outcome
            wait = self._backoff(attempt, rng)
            if record.retry_after_s is not None:
                if record.retry_after_s > self.config.max_retry_after_s:
                    outcome.calls.append(record)
                    outcome.failure = (
                        f"{reason}; Retry-After {record.retry_after_s:g} s is longer than "
                        f"max_retry_after_s ({self.config.max_retry_after_s:g} s)"
                    )
                    return outcome
                wait = max(wait, record.retry_after_s)
            left = deadline - self._clock()
            if wait >= left:
                outcome.calls.append(record)
                outcome.failure = (
                    f"{reason}; no time left to retry within the deadline "
                    f"(the next try would be in {wait:.2f} s)"
                )
                return outcome
            outcome.calls.append(dataclasses.replace(record, backoff_s=wait))
            exchange["backoff_s"] = wait
            log.info(
                "model call failed, retrying",
                endpoint=self.url,
                error=reason,
                attempt=attempt + 1,
                backoff_s=round(wait, 3),
            )
            await self._sleep(wait)
        raise AssertionError("unreachable: the loop returns on its last attempt")

    async def _fetch(
        self, payload: bytes, remaining: float
    ) -> tuple[httpx.Response, tuple[int, str] | None]:
        """POST and read the body incrementally, at most ``max_response_bytes`` of it
        (decoded). Returns the response with what was read of its body, and — when the body
        is larger — (its declared size or the bytes read before stopping, a note)."""
        limit = self.config.max_response_bytes
        oversize: tuple[int, str] | None = None
        data = bytearray()
        async with self._client.stream(
            "POST", self.url, content=payload, timeout=self._timeout(remaining)
        ) as streamed:
            declared = streamed.headers.get("content-length", "")
            if declared.strip().isdigit() and int(declared) > limit:
                oversize = (
                    int(declared),
                    f"Content-Length {int(declared)} is over planner.max_response_bytes "
                    f"({limit}): the body was not read",
                )
            else:
                async for chunk in streamed.aiter_bytes():
                    data += chunk
                    if len(data) > limit:
                        oversize = (
                            len(data),
                            f"reading stopped after {len(data)} bytes, over "
                            f"planner.max_response_bytes ({limit})",
                        )
                        break
            # Leaving the block unread closes the connection: nothing more is received.
            headers = [
                (k, v)
                for k, v in streamed.headers.multi_items()
                if k.lower() not in _UNFRAMED_HEADERS
            ]
            response = httpx.Response(
                streamed.status_code,
                headers=headers,
                content=bytes(data[:limit]),
                request=streamed.request,
            )
        return response, oversize

    def _give_up(self, outcome: ChatOutcome, reason: str) -> str:
        last = outcome.exchanges[-1]["error"] if outcome.exchanges else None
        return f"{last}; {reason}" if last else reason

    async def _attempt(
        self, payload: bytes, turn: int, attempt: int, remaining: float
    ) -> tuple[CallRecord, dict[str, Any], ChatReply | None, bool]:
        """One HTTP call: (record, exchange, reply or None, whether a failure is retryable)."""
        start = self._clock()
        exchange: dict[str, Any] = {
            "turn": turn,
            "attempt": attempt,
            "status": None,
            "headers": {},
            "body": None,
            "error": None,
            "latency_s": 0.0,
            "backoff_s": 0.0,
            "remaining_s": remaining,
            # Unrounded times: the replay planner rebuilds the clock from them, so that its
            # deadline decisions are the ones made here.
        }

        def done(
            error: str | None,
            status: int | None = None,
            reply: ChatReply | None = None,
            retryable: bool = True,
            usage: dict[str, Any] | None = None,
            retry_after: float | None = None,
        ) -> tuple[CallRecord, dict[str, Any], ChatReply | None, bool]:
            latency = max(0.0, self._clock() - start)
            exchange.update(error=error, status=status, latency_s=latency)
            usage = usage or {}
            record = CallRecord(
                turn=turn,
                attempt=attempt,
                latency_s=latency,
                status=status,
                error=error,
                finish_reason=reply.finish_reason if reply else None,
                prompt_tokens=_int(usage.get("prompt_tokens")),
                completion_tokens=_int(usage.get("completion_tokens")),
                retry_after_s=retry_after,
            )
            return record, exchange, reply, retryable

        try:
            # The deadline covers the whole call, body included: a server that trickles an
            # endless body never trips the per-read timeout.
            response, oversize = await asyncio.wait_for(
                self._fetch(payload, remaining), timeout=remaining
            )
        except (asyncio.TimeoutError, httpx.TimeoutException):
            return done(f"timeout: no answer from {self.url} in time")
        except httpx.DecodingError as exc:
            return done(f"transport: the body from {self.url} cannot be decoded: {exc}")
        except httpx.ConnectError as exc:
            return done(f"connect: cannot reach {self.url}: {self.scrub(str(exc)) or 'refused'}")
        except httpx.TransportError as exc:
            kind = type(exc).__name__
            return done(f"transport: {kind} talking to {self.url}: {self.scrub(str(exc))}")
        text = self.scrub(response.text)
        exchange["body"], cut = keep_text(text)
        exchange["headers"] = {
            k: response.headers[k] for k in _KEPT_HEADERS if k in response.headers
        }
        if oversize is not None and response.status_code == 200:
            # What the replay planner needs to refuse the recorded answer the same way (its
            # cut body alone would be small enough to read).
            exchange["headers"]["content-length"] = str(oversize[0])
        notes = [note for note in (oversize[1] if oversize else None, cut) if note]
        if notes:
            exchange["body_note"] = "; ".join(notes)
        status = response.status_code
        if status != 200:
            retry_after = parse_retry_after(response.headers.get("retry-after"))
            preview = " ".join(text.split())[:_ERROR_PREVIEW]
            error = f"HTTP {status} from {self.url}" + (f": {preview}" if preview else "")
            return done(
                error,
                status,
                retryable=status in _RETRY_STATUSES,
                retry_after=retry_after if status in _RETRY_STATUSES else None,
            )
        if oversize is not None:
            # Unusable like a truncated answer: the planner may re-ask once, never loop.
            problem = (
                "the answer is larger than planner.max_response_bytes "
                f"({self.config.max_response_bytes} bytes)"
            )
            return done(problem, status, ChatReply(None, None, None, problem=problem))
        try:
            data = json.loads(text)
            reply = _parse_reply(data)
        except RecursionError:
            return done(f"malformed response from {self.url}: JSON nested too deeply", status)
        except ValueError as exc:
            # A 200 that is not a completion comes from a proxy or a broken server: retry it.
            return done(f"malformed response from {self.url}: {exc}", status)
        usage = data.get("usage") if isinstance(data.get("usage"), dict) else None
        return done(None, status, reply, usage=usage)
