"""The operator page's HTTP server: aiohttp on the daemon's own event loop.

Routes: ``/`` the page (static, no data); ``GET /api/state`` everything the page shows as
JSON (:mod:`assistd.ui.page_state`); ``GET /api/live.jpg`` the newest colour frame;
``GET /api/event/pre.jpg`` and ``/api/event/post.jpg`` the last event's I⁻ and marked I⁺;
``POST /api/stop|veto|ok|pause|resume`` the buttons.

Access. On a loopback address no token is needed, but the ``Host`` header must name the
loopback (a page elsewhere cannot reach us through a rebound DNS name). On any other address
the daemon refuses to start without a token (``ui.token_env`` or ``ui.token_file``), and every
``/api`` request must carry it in ``X-Assistd-Token``. A POST must also carry
``X-Assistd-Request`` — a header no cross-site form can send — so another site open in the
operator's browser cannot press the buttons.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
from aiohttp import web
from pydantic import SecretStr

from assistd.config import UiConfig, parse_listen, resolve_secret
from assistd.errors import ConfigError
from assistd.logs import get_logger
from assistd.loop.supervisor import Stage
from assistd.package_data import UI_PAGE
from assistd.types import Frame
from assistd.ui.page_state import page_state

if TYPE_CHECKING:
    from assistd.loop.pipeline import Pipeline

log = get_logger("assistd.ui")

LIVE_WIDTH = 480
"""Width of the live view (the page shows it small; a 640-wide frame costs twice the CPU)."""
JPEG_QUALITY = 75
TOKEN_HEADER = "X-Assistd-Token"
REQUEST_HEADER = "X-Assistd-Request"
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def encode_jpeg(frame: Frame, width: int | None = None) -> bytes:
    """``frame``'s colour image as JPEG, scaled to ``width`` (aspect kept)."""
    image: npt.NDArray[np.uint8] = frame.color
    if width is not None and image.shape[1] > width:
        height = round(image.shape[0] * width / image.shape[1])
        image = np.asarray(
            cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA), np.uint8
        )
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise ValueError("JPEG encoding failed")
    return data.tobytes()


class _JpegCache:
    """One encoded JPEG per frame, re-encoded at most ``fps`` times a second however many
    pages ask, in a worker thread (the event loop only hands out bytes)."""

    def __init__(self, fps: float, width: int | None) -> None:
        self.min_interval_s = 1.0 / fps
        self.width = width
        self._key: object = None
        self._data: bytes | None = None
        self._encoded_at = -1e9
        self._lock = asyncio.Lock()

    async def get(self, frame: Frame, key: object) -> bytes:
        async with self._lock:
            loop = asyncio.get_running_loop()
            fresh_enough = loop.time() - self._encoded_at < self.min_interval_s
            if self._data is None or (key != self._key and not fresh_enough):
                self._data = await asyncio.to_thread(encode_jpeg, frame, self.width)
                self._key, self._encoded_at = key, loop.time()
            return self._data


class OperatorPage:
    """The page of one pipeline, served at ``config.listen``."""

    def __init__(self, pipeline: Pipeline, config: UiConfig, token: SecretStr | None) -> None:
        assert config.listen is not None
        self.pipeline = pipeline
        self.config = config
        self.host, self.port = parse_listen(config.listen)
        self.token = token
        self.url: str | None = None
        self._live = _JpegCache(config.image_fps, LIVE_WIDTH)
        self._pre = _JpegCache(1.0, None)
        self._runner: web.AppRunner | None = None
        self.app = web.Application(middlewares=[self._guard])
        self.app.router.add_get("/", self._index)
        self.app.router.add_get("/api/state", self._state)
        self.app.router.add_get("/api/live.jpg", self._live_jpeg)
        self.app.router.add_get("/api/event/pre.jpg", self._event_pre)
        self.app.router.add_get("/api/event/post.jpg", self._event_post)
        for name, action in self._buttons().items():
            self.app.router.add_post(f"/api/{name}", action)

    # --- lifetime -------------------------------------------------------------------------

    async def start(self) -> str:
        """Listen; the page's URL. ConfigError naming ``ui.listen`` when it cannot."""
        runner = web.AppRunner(self.app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise ConfigError(
                f"ui.listen {self.config.listen}: cannot listen there: {exc.strerror or exc}"
            ) from exc
        self._runner = runner
        port = runner.addresses[0][1]
        host = f"[{self.host}]" if ":" in self.host else self.host
        self.url = f"http://{host}:{port}/"
        return self.url

    async def close(self) -> None:
        runner, self._runner = self._runner, None
        if runner is not None:
            await runner.cleanup()

    async def serve(self, ready: asyncio.Event) -> None:
        """The supervisor's ``ui`` stage: listen, say where, serve until cancelled."""
        try:
            url = await self.start()
            self.pipeline.state.ui_url = url
            self.pipeline.publish_state()
            log.info("operator page", url=url, token=self.token is not None)
            ready.set()
            await asyncio.Event().wait()
        finally:
            await self.close()

    # --- access ---------------------------------------------------------------------------

    @web.middleware
    async def _guard(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        if is_loopback(self.host) and not is_loopback(_host_name(request.host)):
            return _refuse(403, "this page answers only to a loopback host name")
        if request.path.startswith("/api/"):
            if self.token is not None:
                given = request.headers.get(TOKEN_HEADER, "")
                expected = self.token.get_secret_value()
                if not hmac.compare_digest(given.encode(), expected.encode()):
                    return _refuse(401, f"a valid {TOKEN_HEADER} header is required")
            if request.method == "POST" and request.headers.get(REQUEST_HEADER) != "1":
                return _refuse(403, f"a POST needs the {REQUEST_HEADER}: 1 header")
        response = await handler(request)
        response.headers["Cache-Control"] = "no-store"
        response.headers["X-Content-Type-Options"] = "nosniff"
        return response

    # --- what the page shows --------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.Response(body=UI_PAGE.read_bytes(), content_type="text/html", charset="utf-8")

    async def _state(self, request: web.Request) -> web.StreamResponse:
        body = json.dumps(page_state(self.pipeline, self.config), allow_nan=False)
        return web.Response(text=body, content_type="application/json")

    async def _live_jpeg(self, request: web.Request) -> web.StreamResponse:
        frame = self.pipeline.tap.latest()
        if frame is None:
            return _refuse(404, "no frame yet")
        return _jpeg(await self._live.get(frame, frame.frame_number))

    async def _event_pre(self, request: web.Request) -> web.StreamResponse:
        last = self.pipeline.operator.last_event
        if last is None or last.pre is None:
            return _refuse(404, "no event with an I⁻ yet")
        return _jpeg(await self._pre.get(last.pre, last.event_id))

    async def _event_post(self, request: web.Request) -> web.StreamResponse:
        last = self.pipeline.operator.last_event
        if last is None or last.post_marked is None:
            return _refuse(404, "no event with a marked I⁺ yet")
        return _jpeg(last.post_marked)

    # --- the buttons ----------------------------------------------------------------------

    def _buttons(self) -> dict[str, Handler]:
        operator = self.pipeline.operator

        async def stop(request: web.Request) -> web.StreamResponse:
            moving = await operator.stop()
            return web.json_response({"stopped": True, "was_moving": moving, "paused": True})

        async def veto(request: web.Request) -> web.StreamResponse:
            event_id = operator.veto()
            if event_id is None:
                return _refuse(409, "no plan waits to move the arm")
            return web.json_response({"vetoed": event_id})

        async def ok(request: web.Request) -> web.StreamResponse:
            event_id = operator.ok()
            if event_id is None:
                return _refuse(409, "no plan waits for confirmation")
            return web.json_response({"confirmed": event_id})

        async def pause(request: web.Request) -> web.StreamResponse:
            operator.pause()
            return web.json_response({"paused": True})

        async def resume(request: web.Request) -> web.StreamResponse:
            operator.resume()
            return web.json_response({"paused": False})

        return {"stop": stop, "veto": veto, "ok": ok, "pause": pause, "resume": resume}


def _host_name(host: str | None) -> str:
    """The name part of a ``Host`` header (``[::1]:8080`` → ``::1``)."""
    if not host:
        return ""
    if host.startswith("["):
        return host[1 : host.find("]")]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _refuse(status: int, reason: str) -> web.Response:
    return web.json_response({"error": reason}, status=status)


def _jpeg(data: bytes) -> web.Response:
    return web.Response(body=data, content_type="image/jpeg")


def page_token(config: UiConfig) -> SecretStr | None:
    """The page's token (None: none configured). ConfigError when ``ui.listen`` is not set, or
    is not a loopback address and no token is configured, or the token cannot be read."""
    if config.listen is None:
        raise ConfigError("ui.listen is not set: no address to serve the operator page on")
    host, _ = parse_listen(config.listen)
    token = resolve_secret(config.token_env, config.token_file, "ui.token_file", "token")
    if token is None and not is_loopback(host):
        raise ConfigError(
            f"ui.listen {config.listen} is not a loopback address: the operator page needs a "
            f"token there (export {config.token_env} or set ui.token_file)"
        )
    return token


def add_operator_page(pipeline: Pipeline) -> OperatorPage:
    """Serve ``pipeline``'s operator page at ``ui.listen`` as its ``ui`` stage (READY waits
    for it); see :func:`page_token` for what is refused."""
    config = pipeline.config.ui
    page = OperatorPage(pipeline, config, page_token(config))
    ready = asyncio.Event()
    pipeline.supervisor.add_stage(
        Stage("ui", lambda: page.serve(ready), ready=ready, fatal=(ConfigError,), background=True)
    )
    return page
