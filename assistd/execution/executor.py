"""The executor: a grounded plan on the arm, primitive by primitive, and what happened.

Each pick and place runs exactly the steps grounding planned and checked (no re-planning
here), through :class:`~assistd.execution.primitives.Primitives`, which checks every commanded
pose against the safety limits again right before sending it and runs every step under the
:class:`~assistd.execution.clearance_guard.ClearanceGuard`: while ``is_clear()`` (the monitor's
activity signal) says a person moves in the workspace, the arm is stopped; it resumes when the
workspace is clear, or the plan is aborted after ``safety.human_clear_timeout_s``.

The first failure ends the plan, and the executor never leaves the arm running:

=============  ==============================================================================
kind           what happened, and what the arm is doing afterwards
=============  ==============================================================================
``grasp``      the gripper closed on nothing (the primitive already opened and lifted out)
``safety``     a pose or speed broke a limit: that step was never sent
``occupied``   a person stayed in the workspace: the guard stopped the arm, it stands there
``arm``        no answer, a serial error, a refused or unfinished motion: the driver has
               tried to stop the arm, and the executor tries again (bounded)
``cancelled``  the task was cancelled (shutdown, a newer event): stopped, then re-raised
=============  ==============================================================================

:meth:`Executor.execute` returns an :class:`ExecutionReport` (steps with timings, the error
and whether the stop went through) instead of raising, except for cancellation.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import KW_ONLY, dataclass, field
from typing import Any, Literal

from assistd.arms.base import Arm
from assistd.errors import ArmError
from assistd.execution.clearance_guard import IsClear, WorkspaceOccupied
from assistd.execution.grounded_plan import GroundedPlan, PickTarget, Target
from assistd.execution.primitives import GraspFailed, PrimitiveResult, Primitives
from assistd.execution.safety_limits import SafetyViolation
from assistd.logs import get_logger

log = get_logger("assistd.executor")

ErrorKind = Literal["grasp", "safety", "occupied", "arm", "cancelled"]


@dataclass(frozen=True, slots=True)
class ActionRecord:
    """One primitive of the plan as it ran (``result`` None: it failed before finishing)."""

    target: Target
    result: PrimitiveResult | None
    seconds: float
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        t = self.target
        return {
            "action_index": t.action_index,
            "primitive": "pick" if isinstance(t, PickTarget) else "place",
            "object_id": t.object_id,
            "target_mm": [round(t.x_mm, 2), round(t.y_mm, 2)],
            "yaw_deg": round(t.yaw_deg, 2),
            "seconds": round(self.seconds, 3),
            "steps": []
            if self.result is None
            else [
                {"step": r.step.label, "seconds": round(r.seconds, 3), "result": r.result}
                for r in self.result.steps
            ],
            "pauses": 0 if self.result is None else self.result.pauses,
            "error": self.error,
        }


@dataclass
class ExecutionReport:
    """What the executor did with one grounded plan."""

    records: list[ActionRecord] = field(default_factory=list)
    error: str | None = None
    kind: ErrorKind | None = None
    failed_action: int | None = None
    """Index in the plan's actions of the primitive that failed."""
    stop: str | None = None
    """After a failure: ``"stopped"``, or why the stop could not be confirmed."""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def completed(self) -> list[Target]:
        return [r.target for r in self.records if r.error is None]

    @property
    def pauses(self) -> int:
        return sum(r.result.pauses for r in self.records if r.result is not None)

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "error": self.error,
            "kind": self.kind,
            "failed_action": self.failed_action,
            "stop": self.stop,
            "seconds": round(self.seconds, 3),
            "actions": [r.to_json() for r in self.records],
        }

    def __str__(self) -> str:
        lines = [
            f"{'ok' if self.ok else 'FAILED'} in {self.seconds:.2f} s, "
            f"{len(self.completed)}/{len(self.records)} primitives done"
        ]
        lines += [f"  {r.target}: {r.error or 'done'} ({r.seconds:.2f} s)" for r in self.records]
        if self.error:
            lines.append(f"  error ({self.kind}): {self.error}; arm: {self.stop}")
        return "\n".join(lines)


@dataclass(eq=False)
class Executor:
    """Runs grounded plans on one arm (see the module docstring)."""

    arm: Arm
    primitives: Primitives
    _: KW_ONLY
    is_clear: IsClear | None = None
    stop_timeout_s: float = 5.0

    async def execute(self, grounded: GroundedPlan) -> ExecutionReport:
        report = ExecutionReport()
        start = time.monotonic()
        try:
            for target in grounded.targets:
                if not await self._run(target, report):
                    break
        finally:
            report.seconds = time.monotonic() - start
        log.info(
            "plan executed" if report.ok else "plan failed",
            plan=str(grounded),
            error=report.error,
            kind=report.kind,
            seconds=round(report.seconds, 2),
        )
        return report

    async def _run(self, target: Target, report: ExecutionReport) -> bool:
        name = "pick" if isinstance(target, PickTarget) else "place"
        began = time.monotonic()
        kind: ErrorKind
        try:
            result = await self.primitives.run(
                name, (target.x_mm, target.y_mm), target.steps, is_clear=self.is_clear
            )
        except asyncio.CancelledError:
            report.records.append(ActionRecord(target, None, time.monotonic() - began, "cancelled"))
            report.error, report.kind = "cancelled while the arm was moving", "cancelled"
            report.failed_action = target.action_index
            report.stop = await asyncio.shield(self._stop())
            raise
        except GraspFailed as exc:
            kind = "grasp"
            error: ArmError = exc
        except SafetyViolation as exc:
            kind, error = "safety", exc
        except WorkspaceOccupied as exc:
            kind, error = "occupied", exc
        except ArmError as exc:
            kind, error = "arm", exc
        else:
            report.records.append(ActionRecord(target, result, time.monotonic() - began))
            return True
        report.records.append(ActionRecord(target, None, time.monotonic() - began, str(error)))
        report.error, report.kind, report.failed_action = str(error), kind, target.action_index
        # A missed grasp has already lifted out with the gripper open, and a safety refusal
        # sent nothing; everything else may have left the arm mid-motion.
        report.stop = "stopped" if kind in ("grasp", "safety") else await self._stop()
        return False

    async def _stop(self) -> str:
        """Stop the arm, bounded; a description of the outcome (never raises)."""
        try:
            await asyncio.wait_for(self.arm.stop(), self.stop_timeout_s)
        except asyncio.TimeoutError:
            log.error("arm stop timed out", arm=str(self.arm))
            return f"stop not confirmed within {self.stop_timeout_s:.1f} s"
        except ArmError as exc:
            log.error("arm stop failed", arm=str(self.arm), error=str(exc))
            return f"stop not confirmed: {exc}"
        return "stopped"
