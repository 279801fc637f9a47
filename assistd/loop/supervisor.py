"""The supervisor: every stage as a task of one asyncio loop, under one owner.

Structured concurrency without Python 3.11's TaskGroup (JetPack 6 ships 3.10):

* A stage that returns has finished its work (a recording ran out); when every stage has
  returned the daemon exits 0.
* A stage that raises is logged with its traceback, then either restarted with exponential
  backoff (``Crash.RESTART`` — frame sources) or stops the whole daemon (``Crash.STOP`` — the
  arm executor: a confused arm must not be restarted blindly). A stage that keeps crashing
  beyond ``max_restarts`` within ``restart_window_s`` stops the daemon too.
* SIGINT/SIGTERM request a stop; one that came while the command started up (recorded by
  :mod:`assistd.signals` before these handlers existed) stops it before any stage starts,
  and a stop by signal before READY counts as a stop during start-up
  (:attr:`Supervisor.stopped_in_startup`). Shutdown runs the shutdown hooks in registration
  order (the arm's stop comes first), cancels the stages, then runs the final hooks (session
  flush), all bounded by ``shutdown_timeout_s`` so the process exits well inside systemd's
  stop timeout.
* Under systemd, READY=1 is sent once every stage that declares readiness is ready, WATCHDOG=1
  pings come from a task of this same loop (a stalled loop stops pinging and systemd restarts
  the daemon), STATUS= reports progress and STOPPING=1 precedes shutdown.
"""

from __future__ import annotations

import asyncio
import collections
import enum
import signal
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from assistd import signals
from assistd.config import SupervisorConfig
from assistd.errors import AssistdError, StorageError
from assistd.logs import get_logger
from assistd.sdnotify import Notifier

log = get_logger("assistd.supervisor")


class Crash(str, enum.Enum):
    RESTART = "restart"
    STOP = "stop"


class ExitCode(enum.IntEnum):
    OK = 0
    STAGE_FAILED = 1


@dataclass
class Stage:
    """One long-running coroutine of the pipeline.

    ``run`` is called again on every restart, so it must rebuild whatever it owns. A stage
    with ``ready`` set gates READY=1 until it sets the event (e.g. the camera is open).
    """

    name: str
    run: Callable[[], Awaitable[None]]
    on_crash: Crash = Crash.RESTART
    ready: asyncio.Event | None = None
    fatal: tuple[type[Exception], ...] = ()
    """Errors no restart can fix (a broken recording file): they stop the daemon at once."""
    background: bool = False
    """A helper (a timer) that the daemon does not wait for: it ends when the others have."""
    restarts: int = 0
    _crash_times: collections.deque[float] = field(default_factory=collections.deque)


Hook = Callable[[], Awaitable[None]]
StatusFn = Callable[[], str]


class Supervisor:
    def __init__(self, config: SupervisorConfig, notifier: Notifier | None = None) -> None:
        self.config = config
        self.notifier = notifier or Notifier()
        self.stages: list[Stage] = []
        self._shutdown_hooks: list[tuple[str, Hook]] = []
        self._final_hooks: list[tuple[str, Hook]] = []
        self._status_fn: StatusFn | None = None
        self._stop: asyncio.Event | None = None
        self.stop_reason: str | None = None
        self.failure: str | None = None
        self.failure_error: Exception | None = None
        self.loop_lag_max_s = 0.0
        self.ready = False
        """Every stage that declares readiness was ready (READY=1 sent under systemd)."""
        self.stopped_in_startup = False
        """A signal asked for the stop before :attr:`ready` (also one that came before
        :meth:`run`, recorded by :mod:`assistd.signals`): the session says ``"stopped"``."""

    # --- building ---------------------------------------------------------------------------

    def add_stage(self, stage: Stage) -> Stage:
        self.stages.append(stage)
        return stage

    def on_shutdown(self, name: str, hook: Hook) -> None:
        """Run ``hook`` first thing on shutdown, before stages are cancelled (stop the arm)."""
        self._shutdown_hooks.append((name, hook))

    def on_final(self, name: str, hook: Hook) -> None:
        """Run ``hook`` after every stage has ended (flush and close the session)."""
        self._final_hooks.append((name, hook))

    def set_status(self, status_fn: StatusFn) -> None:
        """A callable whose text is sent as STATUS= with each watchdog ping."""
        self._status_fn = status_fn

    # --- running ----------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
            log.info("stop requested", reason=reason)
        if self._stop is not None:
            self._stop.set()

    async def run(self) -> ExitCode:
        """Run every stage until they finish, one fails fatally, or a stop is requested."""
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        installed = handle_stop_signals(loop, lambda name: self._on_signal(f"signal {name}"))
        # A signal that came before these handlers, while the command started up, was
        # recorded by assistd.signals: stop now. Only then, so that none falls in between.
        if (early := signals.requested()) is not None:
            self._on_signal(early)
        if self.stop_reason is not None:
            self._stop.set()
        # Told to stop before it started: no stage starts (no arm bring-up to cancel half
        # way); the shutdown and final hooks still run (close the arm, flush the session).
        start = not self._stop.is_set()
        tasks = {
            asyncio.create_task(self._supervise(s), name=s.name): s
            for s in (self.stages if start else [])
        }
        helpers = (
            [
                asyncio.create_task(self._announce_ready(), name="sd-ready"),
                asyncio.create_task(self._watchdog(), name="sd-watchdog"),
            ]
            if start
            else []
        )
        stop_wait: asyncio.Task[Any] = asyncio.create_task(self._stop.wait(), name="stop-wait")
        try:
            pending: set[asyncio.Task[Any]] = {
                task for task, stage in tasks.items() if not stage.background
            }
            while pending and not self._stop.is_set():
                _, pending = await asyncio.wait(
                    pending | {stop_wait}, return_when=asyncio.FIRST_COMPLETED
                )
                pending.discard(stop_wait)
            if not pending:
                self.request_stop("all stages finished")
        finally:
            await self._shutdown(tasks, [*helpers, stop_wait])
            for sig in installed:
                loop.remove_signal_handler(sig)
            # Without this, a signal during the last writes would kill the process (143).
            signals.after_supervisor()
        return ExitCode.STAGE_FAILED if self.failure else ExitCode.OK

    def _on_signal(self, reason: str) -> None:
        """SIGINT/SIGTERM: stop; before the pipeline was ready, the stop ends its start-up."""
        if self.stop_reason is None and not self.ready:
            self.stopped_in_startup = True
        self.request_stop(reason)

    async def _supervise(self, stage: Stage) -> None:
        attempt = 0
        while True:
            started = time.monotonic()
            try:
                await stage.run()
                log.info("stage finished", stage=stage.name)
                return
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                # Our own errors explain themselves; anything else gets its traceback.
                log.error(
                    "stage crashed",
                    stage=stage.name,
                    error=str(exc),
                    exc_info=not isinstance(exc, AssistdError),
                )
                if stage.on_crash is Crash.STOP or isinstance(exc, (*stage.fatal, StorageError)):
                    self._fail(f"stage {stage.name!r} crashed: {exc}", exc)
                    return
                if not self._may_restart(stage):
                    self._fail(
                        f"stage {stage.name!r} crashed {stage.restarts + 1} times within "
                        f"{self.config.restart_window_s:g} s; last error: {exc}",
                        exc,
                    )
                    return
            # A stage that ran longer than the longest backoff earns a fresh start.
            if time.monotonic() - started > self.config.restart.max_s:
                attempt = 0
            delay = self.config.restart.delay(attempt)
            attempt += 1
            stage.restarts += 1
            log.warning("restarting stage", stage=stage.name, delay_s=round(delay, 3))
            await asyncio.sleep(delay)

    def _may_restart(self, stage: Stage) -> bool:
        now = time.monotonic()
        window = stage._crash_times
        window.append(now)
        while window and now - window[0] > self.config.restart_window_s:
            window.popleft()
        return len(window) <= self.config.max_restarts

    def _fail(self, reason: str, error: Exception) -> None:
        if self.failure is None:
            self.failure = reason
            self.failure_error = error
        self.request_stop(reason)

    async def _announce_ready(self) -> None:
        gates = [s.ready for s in self.stages if s.ready is not None]
        await asyncio.gather(*(g.wait() for g in gates))
        self.ready = True
        self.notifier.ready(self._status_text())
        log.info("pipeline ready", stages=[s.name for s in self.stages])

    async def _watchdog(self) -> None:
        interval = self.notifier.watchdog_interval() or 1.0
        while True:
            before = time.monotonic()
            await asyncio.sleep(interval)
            # How late the loop woke us: a direct measure of event-loop stalls.
            lag = time.monotonic() - before - interval
            self.loop_lag_max_s = max(self.loop_lag_max_s, lag)
            self.notifier.watchdog()
            self.notifier.status(self._status_text())

    def _status_text(self) -> str:
        if self._status_fn is None:
            return "running"
        try:
            return self._status_fn()
        except Exception as exc:  # a status line must never take the daemon down
            return f"status unavailable: {exc}"

    # --- stopping -----------------------------------------------------------------------------

    async def _shutdown(
        self, tasks: dict[asyncio.Task[None], Stage], helpers: list[asyncio.Task[Any]]
    ) -> None:
        self.notifier.stopping()
        deadline = time.monotonic() + self.config.shutdown_timeout_s
        await self._run_hooks(self._shutdown_hooks, deadline)
        stuck = await _cancel_until_done([*tasks, *helpers], max(0.1, deadline - time.monotonic()))
        for task in stuck:
            log.error("stage did not stop in time", stage=task.get_name())
        await self._run_hooks(self._final_hooks, deadline + 1.0)
        self.notifier.close()
        log.info("stopped", reason=self.stop_reason, failure=self.failure)

    async def _run_hooks(self, hooks: list[tuple[str, Hook]], deadline: float) -> None:
        for name, hook in hooks:
            timeout = max(0.1, deadline - time.monotonic())
            try:
                await asyncio.wait_for(hook(), timeout)
            except asyncio.TimeoutError:
                log.error("shutdown step timed out", step=name, timeout_s=round(timeout, 2))
            except Exception as exc:
                log.error("shutdown step failed", step=name, error=str(exc), exc_info=True)


RECANCEL_S = 0.5
"""How long a cancelled stage may take to end before it is cancelled again."""


async def _cancel_until_done(
    tasks: list[asyncio.Task[Any]], timeout: float
) -> set[asyncio.Task[Any]]:
    """Cancel ``tasks`` and wait up to ``timeout`` for them to end; the ones still running.

    An asyncio cancellation is delivered once, and a task can swallow it without meaning to
    (Python < 3.12's ``wait_for`` returns the result when the awaited call finishes at that very
    moment), which would leave the arm's poll loop running on. So it is re-delivered, every
    :data:`RECANCEL_S`, to whatever is still running, as anyio's cancel scopes do."""
    deadline = time.monotonic() + timeout
    pending = set(tasks)
    while pending:
        for task in pending:
            task.cancel()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        _, pending = await asyncio.wait(pending, timeout=min(RECANCEL_S, remaining))
    return pending


def handle_stop_signals(
    loop: asyncio.AbstractEventLoop, handler: Callable[[str], None]
) -> list[int]:
    """Call ``handler(name)`` on SIGINT/SIGTERM in ``loop``; the signals it could take (none
    off the main thread: tests, embedding, where the owner handles signals)."""
    handled: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, handler, sig.name)
            handled.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):
            pass
    return handled
