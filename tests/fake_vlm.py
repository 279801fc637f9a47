"""A real chat-completions server on 127.0.0.1 for the planner tests, and events to plan.

:class:`FakeVLM` is an ``http.server.ThreadingHTTPServer`` in a thread that implements
``POST /v1/chat/completions``: each request is recorded (headers and JSON body) and answered
with the next scripted :class:`Reply` — any status, headers and body, after an optional delay
(to make the client time out). When the script runs out it answers 500, so a test that makes
more calls than it scripted sees it.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from pydantic import SecretStr

from assistd.config import PlannerConfig
from assistd.planning.base import (
    CLIP_PREFIX,
    POST_MARKED,
    PRE,
    Mode,
    PayloadObject,
    PlannerPayload,
    PlanRequest,
    PlanResult,
)
from assistd.planning.vlm_planner import VlmPlanner
from assistd.types import (
    Event,
    EventSnapshot,
    Frame,
    Grasp,
    Intrinsics,
    ObjectInstance,
    ObjectMap,
    Trigger,
)

API_KEY = "sk-test-0123456789abcdef-SECRET"

# --- scripted replies ---------------------------------------------------------------------


@dataclass(frozen=True)
class Reply:
    status: int = 200
    body: Any = None
    """A dict/list is sent as JSON; str/bytes as they are."""
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0


@dataclass(frozen=True)
class Stream(Reply):
    """A body sent chunk by chunk, as a misbehaving server or proxy would: ``prefix``, then
    ``chunk`` over and over until ``total`` bytes (None: without end — until the client hangs
    up or the server stops), one every ``interval_s``. ``declared`` is the Content-Length
    sent (None: none, the body ends when the connection closes). With ``drip_headers`` the
    headers themselves never end: one byte every ``interval_s``. :attr:`FakeVLM.streamed`
    counts the bytes that left the server."""

    prefix: bytes = b""
    chunk: bytes = b"a" * 65536
    total: int | None = None
    declared: int | None = None
    interval_s: float = 0.001
    drip_headers: bool = False


def completion(
    content: str | None,
    *,
    finish_reason: str = "stop",
    refusal: str | None = None,
    prompt_tokens: int = 1200,
    completion_tokens: int = 80,
) -> Reply:
    message: dict[str, Any] = {"role": "assistant", "content": content}
    if refusal is not None:
        message["refusal"] = refusal
    return Reply(
        body={
            "id": "chatcmpl-test",
            "object": "chat.completion",
            "model": "test-vlm",
            "choices": [{"index": 0, "message": message, "finish_reason": finish_reason}],
            "usage": {
                "prompt_tokens": prompt_tokens,
                "completion_tokens": completion_tokens,
                "total_tokens": prompt_tokens + completion_tokens,
            },
        }
    )


def plan_json(actions: list[dict[str, Any]], goal: str = "complete 2+3=5") -> str:
    return json.dumps({"reasoning": "the person built 2+3=", "goal": goal, "actions": actions})


def pick_place(target: int, reference: int, relation: str = "right") -> list[dict[str, Any]]:
    return [
        {"type": "pick", "target_id": target},
        {"type": "place", "reference_id": reference, "relative_pos": relation, "offset_scale": 1.0},
    ]


GOOD_PLAN = plan_json(pick_place(5, 3))
"""Pick the '5' (ID 5) and place it right of '=' (ID 3) in :func:`number_scene`."""


# --- the server ---------------------------------------------------------------------------


@dataclass
class Received:
    path: str
    headers: dict[str, str]
    body: Any


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        return  # keep pytest's output clean

    def do_POST(self) -> None:
        try:
            length = int(self.headers.get("Content-Length", "0"))
            raw = self.rfile.read(length)
            try:
                body: Any = json.loads(raw)
            except ValueError:
                body = raw.decode("utf-8", "replace")
            fake = self.server.fake
            fake.received.append(Received(self.path, dict(self.headers.items()), body))
            if self.path != "/v1/chat/completions":
                reply = Reply(404, {"error": {"message": f"no route {self.path}"}})
            else:
                reply = fake.next_reply(body)
            if isinstance(reply, Stream):
                self._stream(reply)
                return
            if reply.delay_s and fake.stopping.wait(reply.delay_s):
                return
            if isinstance(reply.body, dict | list):
                data = json.dumps(reply.body).encode()
                ctype = "application/json"
            elif isinstance(reply.body, str):
                data, ctype = reply.body.encode(), "text/plain"
            else:
                data, ctype = (reply.body or b""), "application/octet-stream"
            self.send_response(reply.status)
            self.send_header("Content-Type", reply.headers.get("Content-Type", ctype))
            for key, value in reply.headers.items():
                if key != "Content-Type":
                    self.send_header(key, value)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (a timeout test): nothing to answer

    def do_GET(self) -> None:
        """``GET /v1/models`` (what ``assistd doctor`` asks): the next scripted reply."""
        fake = self.server.fake
        fake.received.append(Received(self.path, dict(self.headers.items()), None))
        reply = fake.next_reply()
        try:
            if isinstance(reply, Stream):
                self._stream(reply)
                return
            data = json.dumps(reply.body if reply.body is not None else {"data": []}).encode()
            self.send_response(reply.status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def _stream(self, reply: Stream) -> None:
        """Send a :class:`Stream` reply until it is done, the client hangs up (the write
        fails) or the server stops."""
        fake = self.server.fake

        def send(data: bytes) -> None:
            self.wfile.write(data)
            fake.count_streamed(len(data))

        if reply.drip_headers:
            send(f"HTTP/1.1 {reply.status} OK\r\nX-Drip: ".encode())
            while not fake.stopping.wait(reply.interval_s):
                send(b"a")
            return
        self.send_response(reply.status)
        self.send_header("Content-Type", "application/json")
        if reply.declared is not None:
            self.send_header("Content-Length", str(reply.declared))
        self.end_headers()
        send(reply.prefix)
        sent = len(reply.prefix)
        while reply.total is None or sent < reply.total:
            piece = reply.chunk if reply.total is None else reply.chunk[: reply.total - sent]
            send(piece)
            sent += len(piece)
            if fake.stopping.wait(reply.interval_s):
                return


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    fake: FakeVLM


class FakeVLM:
    """``with FakeVLM(replies) as vlm:`` serves ``vlm.base_url`` until the block ends."""

    def __init__(
        self, replies: Iterable[Reply] = (), responder: Callable[[Any], Reply] | None = None
    ) -> None:
        """``responder`` answers (from the request body) once the scripted replies run out."""
        self.replies = list(replies)
        self.responder = responder
        self.received: list[Received] = []
        self.stopping = threading.Event()
        self._lock = threading.Lock()
        self.streamed = 0
        """Bytes :class:`Stream` replies have sent so far (all of them together)."""
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.fake = self
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )

    @property
    def base_url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def config(self, folder: Path, extra: str = "") -> Path:
        """``folder/vlm.toml``: the openai planner on this server (``extra``: more
        ``[planner]`` lines)."""
        path = folder / "vlm.toml"
        path.write_text(
            f"[planner]\nkind = 'openai'\nbase_url = '{self.base_url}'\nmodel = 'test-vlm'\n"
            + extra
        )
        return path

    def planner_config(self, **values: Any) -> PlannerConfig:
        """The openai planner on this server (``values``: its other settings)."""
        return PlannerConfig(**({"kind": "openai", "base_url": self.base_url} | values))

    def next_reply(self, body: Any = None) -> Reply:
        with self._lock:
            if self.replies:
                return self.replies.pop(0)
        if self.responder is not None:
            return self.responder(body)
        return Reply(500, {"error": {"message": "the test scripted no more replies"}})

    def count_streamed(self, n: int) -> None:
        with self._lock:
            self.streamed += n

    def __enter__(self) -> FakeVLM:
        self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stopping.set()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)

    @property
    def calls(self) -> int:
        return len(self.received)


# --- events to plan -----------------------------------------------------------------------

INTRINSICS = Intrinsics(width=640, height=480, fx=615.4, fy=615.1, ppx=322.6, ppy=238.9)


def jpeg(shade: int, size: tuple[int, int] = (48, 64)) -> bytes:
    image = np.full((*size, 3), shade, np.uint8)
    cv2.putText(image, str(shade), (4, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 1)
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return bytes(data.tobytes())


def instance(
    object_id: int,
    anchor: tuple[float, float],
    symbol: str | None = None,
    centroid_cam: tuple[float, float, float] = (0.0, 0.0, 0.6),
    confidence: float = 1.0,
) -> ObjectInstance:
    u, v = anchor
    return ObjectInstance(
        id=object_id,
        box=(int(u) - 10, int(v) - 10, int(u) + 10, int(v) + 10),
        mask=np.zeros((4, 4), bool),
        score=0.9,
        anchor=anchor,
        centroid_cam=centroid_cam,
        size_m=(0.03, 0.03, 0.03),
        grasp=Grasp(centroid_cam, 0.0, 0.03),
        symbol=symbol,
        symbol_confidence=confidence if symbol is not None else 0.0,
    )


def frame(number: int, shade: int = 90) -> Frame:
    color = np.full((48, 64, 3), shade, np.uint8)
    depth = np.full((48, 64), 600, np.uint16)
    return Frame(color, depth, 0.001, INTRINSICS, number / 30.0, number)


def number_scene() -> ObjectMap:
    """2 + 3 = in a row (IDs 0–3), candidates 5, 7, 1 (IDs 5, 6, 7)."""
    row = [(0, "2"), (1, "+"), (2, "3"), (3, "=")]
    tray = [(5, "5"), (6, "7"), (7, "1")]
    objects = {i: instance(i, (200.0 + 40 * k, 240.0), s) for k, (i, s) in enumerate(row)}
    objects |= {i: instance(i, (200.0 + 40 * k, 360.0), s) for k, (i, s) in enumerate(tray)}
    return ObjectMap(objects)


def make_request(
    mode: Mode = "proposed",
    object_map: ObjectMap | None = None,
    *,
    event_id: str = "e0001",
    clip: int = 4,
    with_pre: bool = True,
) -> PlanRequest:
    """A request whose payload holds every image any mode could want."""
    object_map = object_map if object_map is not None else number_scene()
    images: list[tuple[str, bytes]] = []
    if with_pre:
        images.append((PRE, jpeg(60)))
    images.append((POST_MARKED, jpeg(200)))
    images += [(f"{CLIP_PREFIX}{i:02d}", jpeg(100 + i)) for i in range(clip)]
    objects = tuple(PayloadObject(i, object_map[i].anchor) for i in object_map.ids())
    trigger = {
        "always_on": Trigger.PERIODIC,
        "request_driven": Trigger.REQUEST,
    }.get(mode, Trigger.EVENT)
    snapshot = EventSnapshot(
        event_id=event_id,
        trigger=trigger,
        pre=frame(10, 60) if with_pre else None,
        post=frame(40, 200),
        onset_frame=12,
        offset_frame=38,
        onset_t=0.4,
        offset_t=1.27,
        clip=tuple(frame(20 + 5 * i) for i in range(clip)),
    )
    return PlanRequest(Event(snapshot, object_map), mode, PlannerPayload(tuple(images), objects))


# --- planning -----------------------------------------------------------------------------


async def plan_once(
    config: PlannerConfig,
    request: PlanRequest | None = None,
    key: str | None = API_KEY,
    **planner_options: Any,
) -> PlanResult:
    """One decision of a fresh :class:`VlmPlanner` on ``config`` (``key``: the model key, None
    for none; ``planner_options``: its keyword arguments), closed afterwards whatever happens.
    ``request`` defaults to :func:`make_request`'s."""
    planner = VlmPlanner(config, SecretStr(key) if key is not None else None, **planner_options)
    try:
        return await planner.plan(request if request is not None else make_request())
    finally:
        await planner.aclose()
