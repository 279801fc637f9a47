"""One daemon thread for every call to the arm's serial port, and the loop-side bound of a call.

pymycobot's calls block; running them in turn on one thread keeps the event loop free and two
commands off the wire at once (see docs/mycobot.md). A daemon thread, so a call wedged in the
kernel cannot hang the daemon's exit.
"""

from __future__ import annotations

import asyncio
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any, ParamSpec, TypeVar

P = ParamSpec("P")
T = TypeVar("T")


class SerialWorker(Executor):
    """A single daemon thread that runs submitted calls one at a time, in order.

    Not a ThreadPoolExecutor: its workers are joined at interpreter exit, so one serial call
    wedged in the kernel would hang the daemon's shutdown; a daemon thread cannot.
    """

    def __init__(self, name: str) -> None:
        self._queue: queue.SimpleQueue[
            tuple[Future[Any], Callable[..., Any], tuple[Any, ...], dict[str, Any]] | None
        ] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._shut = False
        self.finished: Future[None] = Future()
        """Done once the thread has left its loop (after shutdown and the call in flight)."""
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        with self._lock:
            if self._shut:
                raise RuntimeError("the serial worker is shut down")
            future: Future[T] = Future()
            self._queue.put((future, fn, args, kwargs))
            return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            if not self._shut:
                self._shut = True
                if cancel_futures:
                    self._cancel_queued()
                self._queue.put(None)
        if wait:
            self._thread.join()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _cancel_queued(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                item[0].cancel()

    def _run(self) -> None:
        try:
            self._serve()
        finally:
            self.finished.set_result(None)

    def _serve(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            future, fn, args, kwargs = item
            if not future.set_running_or_notify_cancel():
                continue  # cancelled while queued: the caller gave up on it
            try:
                result = fn(*args, **kwargs)
            except BaseException as exc:
                future.set_exception(exc)
            else:
                future.set_result(result)


async def bounded(future: asyncio.Future[T], timeout: float) -> T:
    """``asyncio.wait_for(future, timeout)`` without its Python < 3.12 flaw: a cancellation
    that arrives just as the call finishes is swallowed there (the result is returned), and a
    shutdown would leave the motion's poll loop running. ``asyncio.wait`` never swallows it."""
    try:
        done, _ = await asyncio.wait({future}, timeout=timeout)
    except asyncio.CancelledError:
        future.cancel()
        raise
    if not done:
        future.cancel()
        raise asyncio.TimeoutError
    return future.result()
