"""What a person at the operator page can do to the running loop, and what it shows them.

The controller asks :meth:`Operator.approve` before a plan moves the arm: with
``planner.confirm = "ui"`` the plan waits for OK (or a veto) until ``confirm_timeout_s``;
with ``"never"`` it goes at once unless it was vetoed while the planner worked or assistance
is paused. :meth:`Operator.stop` halts the arm now (SIGTERM's first step), cancels the robot
phase and pauses assistance; the daemon stays up. Everything here runs on the event loop, so
the page's handlers and the controller never race.
"""

from __future__ import annotations

import asyncio
import enum
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Literal

from assistd.logs import get_logger
from assistd.types import Frame

log = get_logger("assistd.operator")

STOP_TIMEOUT_S = 2.0
"""Longest the page's Stop waits for the arm's answer (the command is sent at once)."""


class Verdict(str, enum.Enum):
    GO = "go"
    VETOED = "vetoed"
    PAUSED = "paused"
    NOT_CONFIRMED = "not_confirmed"


@dataclass(frozen=True)
class Pending:
    """The plan in hand, in words, while it waits to move the arm."""

    event_id: str
    text: str
    since: float
    """Wall-clock time (``time.time()``) it started waiting."""
    deadline: float | None
    """When an unconfirmed plan becomes a wait (wall clock); None when nothing is asked."""


@dataclass(frozen=True)
class LastEvent:
    """The last event's images as the page shows them: I⁻ (a frame, encoded when asked) and
    the marked I⁺ the planner saw (JPEG)."""

    event_id: str
    pre: Frame | None
    post_marked: bytes | None


class Operator:
    def __init__(
        self,
        confirm: Literal["never", "ui"] = "never",
        confirm_timeout_s: float = 30.0,
        stop_arm: Callable[[], Awaitable[None]] | None = None,
    ) -> None:
        self.confirm = confirm
        self.confirm_timeout_s = confirm_timeout_s
        self.stop_arm = stop_arm
        self.paused = False
        self.pending: Pending | None = None
        self.last_event: LastEvent | None = None
        self.stops = 0
        self._in_hand: str | None = None
        self._vetoed: str | None = None
        self._answer: asyncio.Future[Verdict] | None = None
        self._motion: asyncio.Task[object] | None = None

    # --- the controller's side ------------------------------------------------------------

    def begin(self, event_id: str) -> None:
        """The controller took ``event_id`` in hand (planning starts)."""
        self._in_hand, self._vetoed, self.pending = event_id, None, None

    def seen(self, event: LastEvent) -> None:
        self.last_event = event

    async def approve(self, event_id: str, text: str) -> Verdict:
        """May the plan ``text`` of ``event_id`` move the arm now?"""
        if self._vetoed == event_id:
            return Verdict.VETOED
        if self.paused:
            return Verdict.PAUSED
        if self.confirm == "never":
            return Verdict.GO
        now = time.time()
        self.pending = Pending(event_id, text, now, now + self.confirm_timeout_s)
        self._answer = asyncio.get_running_loop().create_future()
        log.info("plan waits for confirmation", event_id=event_id, plan=text,
                 timeout_s=self.confirm_timeout_s)  # fmt: skip
        try:
            return await asyncio.wait_for(asyncio.shield(self._answer), self.confirm_timeout_s)
        except asyncio.TimeoutError:
            return Verdict.NOT_CONFIRMED
        finally:
            self._answer, self.pending = None, None

    def moving(self, motion: asyncio.Task[object] | None) -> None:
        """The robot phase now running (None once it is over), for :meth:`stop`."""
        self._motion = motion
        if motion is not None:
            self.pending = None

    def done(self, event_id: str) -> None:
        """``event_id`` has its decision recorded."""
        if self._in_hand == event_id:
            self._in_hand, self._vetoed, self.pending = None, None, None

    # --- the page's side ------------------------------------------------------------------

    def veto(self) -> str | None:
        """Cancel the plan in hand before it moves the arm; the vetoed event, or None when
        there is nothing to veto (no event in hand, or the arm already moving: use Stop)."""
        if self._answer is not None and not self._answer.done():
            self._answer.set_result(Verdict.VETOED)
        elif self._in_hand is None or self._motion is not None:
            return None
        self._vetoed = self._in_hand
        log.warning("plan vetoed on the operator page", event_id=self._in_hand)
        return self._in_hand

    def ok(self) -> str | None:
        """Confirm the plan waiting for OK; its event, or None when none waits."""
        if self._answer is None or self._answer.done() or self.pending is None:
            return None
        self._answer.set_result(Verdict.GO)
        log.info("plan confirmed on the operator page", event_id=self.pending.event_id)
        return self.pending.event_id

    def pause(self) -> None:
        """No plan moves the arm until :meth:`resume` (the monitor keeps watching)."""
        self.paused = True
        if self._answer is not None and not self._answer.done():
            self._answer.set_result(Verdict.PAUSED)
        log.warning("assistance paused on the operator page")

    def resume(self) -> None:
        self.paused = False
        log.info("assistance resumed on the operator page")

    async def stop(self) -> bool:
        """Stop the arm now, cancel the robot phase and pause assistance; whether a robot
        phase was running. The stop is sent before anything else."""
        motion = self._motion
        self.stops += 1
        self.paused = True
        if self._answer is not None and not self._answer.done():
            self._answer.set_result(Verdict.PAUSED)
        log.warning("stop pressed on the operator page", moving=motion is not None)
        if self.stop_arm is not None:
            try:
                await asyncio.wait_for(self.stop_arm(), STOP_TIMEOUT_S)
            except Exception as exc:  # the robot phase is cancelled all the same
                log.error("arm stop from the operator page failed", error=str(exc))
        if motion is not None and not motion.done():
            motion.cancel()
        return motion is not None
