"""People: each step of a primitive runs under a :class:`ClearanceGuard` watching ``is_clear()``.

``is_clear()`` is the monitor's activity signal. A person moving in the workspace **stops** the
arm — a stop, not a firmware pause: stop is the one command every firmware honours, it clears
the motion queue, and nothing half-planned is left behind — then the guard waits for the
workspace to clear and re-sends the interrupted step from where the arm stands (a straight-line
step stays on its line), or gives up after ``clear_timeout_s`` with :class:`WorkspaceOccupied`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from assistd.arms.base import Arm
from assistd.errors import ArmError
from assistd.logs import get_logger

log = get_logger("assistd.primitives")

T = TypeVar("T")
IsClear = Callable[[], Awaitable[bool]]
"""True while no person is moving in the workspace."""


class WorkspaceOccupied(ArmError):
    """A person stayed in the workspace past the timeout; the arm was stopped."""


class ClearanceGuard:
    """Runs one step at a time while watching ``is_clear()``; see the module docstring."""

    def __init__(self, arm: Arm, is_clear: IsClear, *, timeout_s: float, poll_s: float) -> None:
        self.arm = arm
        self.is_clear = is_clear
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self.pauses = 0
        """How often a person stopped the arm (for the execution record)."""

    async def run(self, label: str, action: Callable[[], Awaitable[T]]) -> T:
        while True:
            await self._wait_until_clear(label)
            step = asyncio.ensure_future(action())
            watch = asyncio.ensure_future(self._until_blocked())
            try:
                await asyncio.wait({step, watch}, return_when=asyncio.FIRST_COMPLETED)
            except BaseException:
                await _cancel(step, watch)
                raise
            if step.done():
                await _cancel(watch)
                return step.result()  # the step's own ArmError propagates from here
            # A person (or is_clear failed): halt first, questions later.
            failed = await _cancel(step)
            self.pauses += 1
            log.warning("person in the workspace: stopping the arm", step=label)
            await self.arm.stop()
            if failed is not None:
                raise failed
            watch.result()  # re-raises if is_clear() itself failed
            await self._wait_until_clear(label)
            log.info("workspace clear: resuming", step=label)

    async def _until_blocked(self) -> None:
        # is_clear() is a query, not an event: polling it is the contract.
        while await self.is_clear():  # noqa: ASYNC110
            await asyncio.sleep(self.poll_s)

    async def _wait_until_clear(self, label: str) -> None:
        if await self.is_clear():
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        while True:
            await asyncio.sleep(self.poll_s)
            if await self.is_clear():
                return
            if loop.time() >= deadline:
                raise WorkspaceOccupied(
                    f"{label}: a person stayed in the workspace for {self.timeout_s:.1f} s "
                    f"(safety.human_clear_timeout_s); aborted with the arm stopped"
                )


async def _cancel(*tasks: asyncio.Future[Any]) -> BaseException | None:
    """Cancel and await ``tasks``; the first real exception one of them ended with.

    ``asyncio.wait`` raises CancelledError only when the *caller* is cancelled meanwhile (a
    shutdown), never for the tasks' own ends; suppressing CancelledError around ``await task``
    would swallow the caller's cancellation too, and the arm would carry on with the plan."""
    for task in tasks:
        task.cancel()
    try:
        await asyncio.wait(tasks)
    except asyncio.CancelledError:
        await asyncio.wait(tasks)  # they are ending: let them, then pass the cancellation on
        raise
    found: BaseException | None = None
    for task in tasks:
        if not task.cancelled() and task.exception() is not None:
            found = found or task.exception()
    return found
