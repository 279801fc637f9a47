"""RealSense frames: a live D435i or a ``.bag``/``.db3`` recording, through one ``rs.pipeline``.

Both modes share every step after opening (:mod:`~assistd.sources.rs_stream`): colour + depth
streams, depth aligned to colour, colour intrinsics and depth scale read from the device (or the
recording's device), arrays copied out of the SDK's frame pool, and every blocking SDK call in a
worker thread. Opening is :mod:`~assistd.sources.rs_live` or :mod:`~assistd.sources.rs_playback`.

They differ only in pacing and in what happens when frames stop coming. A recording is read
as fast as the consumer takes frames or, with ``real_time``, paced by its frames' own
timestamps; it ends (``EndOfStream``) or is broken (``RecordingError``). A live camera is never
given up on: a late frame is logged, and a device error or unplug closes the pipeline and
reopens it with exponential backoff.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import threading
import time
from pathlib import Path

from assistd.config import RealSenseCamera, RecordingCamera
from assistd.errors import CameraError, EndOfStream, FrameTimeout, RecordingError, SourceError
from assistd.frame_pool import FramePool
from assistd.logs import get_logger

# Called through their modules, where a test can stand in for the camera.
from assistd.sources import rs_live, rs_playback
from assistd.sources.rs_stream import StartedStream, playback_finished, to_frame
from assistd.types import Frame

log = get_logger(__name__)

_POLL_MS = 100
"""Slice of every SDK wait: bounds how long ``stop()`` and end-of-file detection take."""
_TIMEOUTS_BEFORE_RECONNECT = 3
"""Consecutive live frame timeouts after which the pipeline is reopened even if the camera is
still enumerated (a wedged USB stream recovers only by restarting it)."""


class _Wait(enum.Enum):
    """Why a wait for a frameset ended without one."""

    TIMEOUT = "timeout"
    END = "end"  # the recording has been read to its end
    CLOSED = "closed"  # stop() was called


class RealSenseSource:
    """A :class:`~assistd.sources.base.FrameSource` over pyrealsense2, live or recorded."""

    def __init__(self, config: RealSenseCamera | RecordingCamera) -> None:
        self._config = config
        self._stream: StartedStream | None = None
        self.frame_pool = FramePool()
        """The frames' colour and depth buffers, reused once no stage holds them."""
        self._closing = threading.Event()
        # Serialises SDK calls between a waiting worker thread and stop().
        self._sdk_lock = threading.Lock()
        self._serial = config.serial if isinstance(config, RealSenseCamera) else None
        self._started = False
        self._frames_read = 0
        self._late = 0
        self._clock: tuple[float, float] | None = None
        """(monotonic time, device ms) of the frame that anchors real-time pacing."""

    def __str__(self) -> str:
        if isinstance(self._config, RecordingCamera):
            return f"Recording({self._config.path.name})"
        return f"RealSense({self._serial or 'any'})"

    @property
    def is_recording(self) -> bool:
        return isinstance(self._config, RecordingCamera)

    # --- FrameSource --------------------------------------------------------------------

    async def start(self) -> None:
        """Open the camera or the file; CameraError / RecordingError say what is wrong."""
        if self._stream is not None:
            return
        self._closing.clear()
        self._clock = None
        self._stream = await asyncio.to_thread(self._open)
        self._serial = self._stream.serial
        self._started = True
        log.info(
            "source.started",
            source=str(self),
            width=self._stream.intrinsics.width,
            height=self._stream.intrinsics.height,
            depth_scale=self._stream.depth_scale,
            aligned_by_sdk=self._stream.align is not None,
        )

    async def read(self) -> Frame:
        """The next aligned frame; see the module docstring for how each mode fails."""
        if not self._started:
            raise SourceError(f"{self}: read() before start() or after stop()")
        while True:
            stream = self._stream or await self._reconnect()
            try:
                result = await asyncio.to_thread(self._next, stream)
            except RuntimeError as exc:
                await self._device_failed(stream, exc)
                continue
            if isinstance(result, Frame):
                self._frames_read += 1
                self._late = 0
                if isinstance(self._config, RecordingCamera) and self._config.real_time:
                    return await self._when_due(result)
                return result
            await self._no_frame(stream, result)

    async def stop(self) -> None:
        """Release the device or file; idempotent, and safe after a failed or no start."""
        self._closing.set()
        self._started = False
        stream, self._stream = self._stream, None
        if stream is not None:
            await asyncio.to_thread(self._close, stream)
            log.info("source.stopped", source=str(self), frames=self._frames_read)

    async def _when_due(self, frame: Frame) -> Frame:
        """Hold a recorded frame until its timestamp comes round again on the wall clock."""
        now = time.monotonic()
        if self._clock is None:
            self._clock = (now, frame.device_time_ms)
            return frame
        wall0, device0 = self._clock
        due = wall0 + (frame.device_time_ms - device0) / 1000.0
        if abs(due - now) > self._config.frame_timeout_s:
            # A timestamp jump in the file, or a consumer that stalled: restart the clock here
            # rather than sleep for the jump or burst out the backlog.
            log.warning("recording.pacing_reset", source=str(self), off_by_s=round(due - now, 3))
            self._clock = (now, frame.device_time_ms)
            return frame
        if due > now:
            await asyncio.sleep(due - now)
        return frame

    # --- what read() does when no frame came -----------------------------------------------

    async def _no_frame(self, stream: StartedStream, why: _Wait) -> None:
        """Raise for a recording or a stop; for a live camera, log and maybe reconnect."""
        if why is _Wait.CLOSED:
            raise SourceError(f"{self}: stopped")
        timeout = self._config.frame_timeout_s
        if why is _Wait.END:
            self._check_complete(stream)
            raise EndOfStream(f"{self}: end of recording after {self._frames_read} frames")
        if self.is_recording:
            raise FrameTimeout(f"{self}: no frame within {timeout:g} s")
        self._late += 1
        log.warning("camera.frame_timeout", source=str(self), timeout_s=timeout, late=self._late)
        present = await asyncio.to_thread(rs_live.device_present, stream.serial)
        if not present or self._late >= _TIMEOUTS_BEFORE_RECONNECT:
            reason = "camera disappeared" if not present else "repeated frame timeouts"
            await self._drop(stream, reason)

    def _check_complete(self, stream: StartedStream) -> None:
        """Playback that ends short of the file's own frame count was cut off: the SDK reports
        a file truncated or damaged while it plays as a plain end of stream (measured), which
        would pass a broken recording off as a shorter one."""
        expected = stream.recorded_frames
        if expected is None or self._frames_read >= expected - max(3, expected // 50):
            return
        raise RecordingError(
            f"{self._recording_path()}: playback ended after {self._frames_read} of the "
            f"{expected} frames the recording holds: the file is truncated or damaged"
        )

    async def _device_failed(self, stream: StartedStream, exc: RuntimeError) -> None:
        if self.is_recording:
            raise RecordingError(
                f"{self._recording_path()}: playback failed (is the file damaged?): {exc}"
            ) from exc
        if self._closing.is_set():
            raise SourceError(f"{self}: stopped") from exc
        await self._drop(stream, f"device error: {exc}")

    async def _drop(self, stream: StartedStream, reason: str) -> None:
        log.warning("camera.lost", source=str(self), reason=reason)
        self._stream = None
        self._late = 0
        await asyncio.to_thread(self._close, stream)

    async def _reconnect(self) -> StartedStream:
        """Reopen the live camera, backing off exponentially; only stop() ends the attempts."""
        assert isinstance(self._config, RealSenseCamera)
        backoff = self._config.reconnect
        attempt = 0
        while True:
            delay = backoff.delay(attempt)
            log.warning("camera.reconnecting", source=str(self), attempt=attempt + 1, in_s=delay)
            await asyncio.sleep(delay)
            if self._closing.is_set():
                raise SourceError(f"{self}: stopped")
            try:
                stream = await asyncio.to_thread(self._open)
            except CameraError as exc:
                log.warning("camera.reconnect_failed", source=str(self), error=str(exc))
                attempt += 1
                continue
            if self._closing.is_set():  # stop() ran while the pipeline was starting
                await asyncio.to_thread(self._close, stream)
                raise SourceError(f"{self}: stopped")
            self._stream, self._serial = stream, stream.serial
            log.warning("camera.reconnected", source=str(self), attempts=attempt + 1)
            return stream

    # --- worker-thread side ------------------------------------------------------------------

    def _open(self) -> StartedStream:
        if isinstance(self._config, RecordingCamera):
            return rs_playback.open_recording(self._config)
        return rs_live.open_live(self._config)

    def _next(self, stream: StartedStream) -> Frame | _Wait:
        """Wait (in slices) for the next frameset and turn it into an owned Frame."""
        deadline = time.monotonic() + self._config.frame_timeout_s
        while True:
            with self._sdk_lock:
                if self._closing.is_set():
                    return _Wait.CLOSED
                # Read before waiting: if playback had already stopped and a whole slice brings
                # nothing, every frame it read has been delivered.
                finished = playback_finished(stream.playback)
                ok, frameset = stream.pipeline.try_wait_for_frames(_POLL_MS)
            if ok:
                frame = to_frame(stream, frameset, time.monotonic(), self.frame_pool)
                if stream.playback is not None:
                    frame = dataclasses.replace(frame, timestamp=frame.device_time_ms / 1000.0)
                return frame
            if finished:
                return _Wait.END
            if time.monotonic() >= deadline:
                return _Wait.TIMEOUT

    def _close(self, stream: StartedStream) -> None:
        with self._sdk_lock, contextlib.suppress(RuntimeError):
            stream.pipeline.stop()

    def _recording_path(self) -> Path:
        assert isinstance(self._config, RecordingCamera)
        return self._config.path
