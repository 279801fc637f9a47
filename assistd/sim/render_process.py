"""The simulated camera's renderer in a process of its own, as a real camera is a device of its own.

Rendering a 640x480 RGB-D frame is 10-20 ms of numpy, much of it holding the GIL. In the
daemon's process it competes with everything the daemon does — the monitor, parsing, grounding,
the serial thread — and measured here made the decision path several times slower than on an
idle interpreter: a benchmark of the daemon would mostly measure the simulator. In a child
process it runs beside the daemon instead, on another core, the way a RealSense's frames
arrive from the SDK's own threads.

:class:`RenderProcess` has :class:`~assistd.sim.render.Renderer`'s ``render`` signature. The
child builds the same renderer (same calibration, seed, noise and intrinsics), so a frame is
bit-for-bit the one a local renderer gives; each call sends the world and primitives (a few
kilobytes) and gets the colour and depth images back (1.5 MB). The child is started with
``spawn`` (the parent has threads: ``fork`` would copy their locks), exits when its pipe
closes, and is ended by :meth:`close` or when the object is collected.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import threading
import weakref
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from assistd.errors import SourceError
from assistd.frame_pool import FramePool
from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger
from assistd.sim.primitives import Primitive
from assistd.sim.render import Renderer, RendererBase
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.world import World
from assistd.types import Frame, Intrinsics

log = get_logger(__name__)

_JOIN_S = 2.0


class RenderProcess(RendererBase):
    """A :class:`Renderer` running in a child process (see the module docstring)."""

    def _start(self) -> None:
        # The renderer's own settings, without building its tables (tens of MB) here too.
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_serve,
            args=(child, self.calibration, self.seed, self.noise, self.intrinsics),
            name="assistd-sim-render",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._lock = threading.Lock()
        self.frame_pool = FramePool()  # the frames' buffers, reused once no stage holds them
        self._finalizer = weakref.finalize(self, _shut_down, self._process, self._conn)
        log.debug("render process started", pid=self._process.pid)

    def render(
        self,
        world: World,
        primitives: Sequence[Primitive] = (),
        *,
        frame_number: int = 0,
        timestamp: float = 0.0,
        gain: float | None = None,
        layers: Sequence[Sequence[Primitive]] = (),
    ) -> Frame:
        """Render one aligned RGB-D frame in the child; the same inputs give the same frame
        as :meth:`Renderer.render`."""
        with self._lock:
            if not self._finalizer.alive:
                raise SourceError("the simulator's render process is closed")
            try:
                self._conn.send(
                    (world, list(primitives), frame_number, timestamp, gain, list(layers))
                )
                reply = self._conn.recv()
                if not isinstance(reply, BaseException):
                    k = self.intrinsics
                    color = self.frame_pool.take((k.height, k.width, 3), np.uint8)
                    depth = self.frame_pool.take((k.height, k.width), np.uint16)
                    # Flat views: a memoryview's length is its first dimension's.
                    self._conn.recv_bytes_into(color.reshape(-1))
                    self._conn.recv_bytes_into(depth.reshape(-1))
            except (EOFError, OSError) as exc:
                code = self._process.exitcode
                raise SourceError(
                    f"the simulator's render process died (exit code {code}): {exc}; its own "
                    "error is on stderr (a script that starts the simulator needs an "
                    "`if __name__ == '__main__':` guard: the child imports the script)"
                ) from exc
        if isinstance(reply, BaseException):
            raise reply
        depth_scale, time_s, number = reply
        return Frame(color, depth, depth_scale, self.intrinsics, time_s, number)

    @property
    def alive(self) -> bool:
        """Not closed, and the child still running."""
        return self._finalizer.alive and self._process.is_alive()

    def close(self) -> None:
        """End the child (idempotent)."""
        with self._lock:
            self._finalizer()


def _shut_down(process: Any, conn: Connection) -> None:
    with contextlib.suppress(OSError, ValueError):
        conn.send(None)
    conn.close()
    process.join(_JOIN_S)
    if process.is_alive():
        process.terminate()
        process.join(_JOIN_S)


def _serve(
    conn: Connection,
    calibration: Calibration,
    seed: int,
    noise: NoiseModel,
    intrinsics: Intrinsics,
) -> None:
    """The child: render what the pipe asks for until it closes or says None."""
    from assistd.malloc_tuning import FRAMES_ON_HEAP, tune_malloc

    tune_malloc(FRAMES_ON_HEAP)  # the same few image sizes every frame: the heap reuses them
    renderer = Renderer(calibration, seed=seed, noise=noise, intrinsics=intrinsics)
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return  # the parent has gone
        if request is None:
            return
        world, primitives, frame_number, timestamp, gain, layers = request
        try:
            frame = renderer.render(
                world,
                primitives,
                frame_number=frame_number,
                timestamp=timestamp,
                gain=gain,
                layers=layers,
            )
        except Exception as exc:  # the parent raises it where render() was called
            with contextlib.suppress(OSError, ValueError):
                conn.send(exc)
            continue
        try:
            # The images as raw bytes after a small header: no pickle copy on either side,
            # and the parent reads them straight into the frame's arrays.
            conn.send((frame.depth_scale, frame.timestamp, frame.frame_number))
            conn.send_bytes(np.ascontiguousarray(frame.color).reshape(-1).data)
            conn.send_bytes(np.ascontiguousarray(frame.depth).reshape(-1).data)
        except (OSError, ValueError):
            return
